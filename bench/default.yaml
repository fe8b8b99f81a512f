# bench-run default: the simulated plant (sim-plant, a separate process) on the unixcan bus
# (Unix domain sockets, no kernel CAN support needed, nothing leaves the machine), real time.
# This file holds every default of the bench config: a user config (bench/lab.yaml, --config) is
# read over it key by key; unknown keys are errors. Types and ranges: SCHEMA in bench/config.py.
bus:
  interface: unixcan
  channel: dropbench
  bitrate: 1000000
  receive_own_messages: false
  dbc: null           # the rig's DBC (must describe the frames of drivers/dropbench.dbc)
plant:
  process: true        # the plant in its own process: it does not steal the loop's time (GIL)
  rig: null            # null = sim_plant's packaged default rig
  model: linear
  substeps: 10
  seed: 0
  perfect_sensors: false
  startup_timeout_s: 10.0
  priority: 40         # SCHED_FIFO for the plant process (warned about, not fatal, when refused)
  # lockstep: a command acts this long after its sample (real time: as it arrives, ~0.15-0.3 ms).
  # 0 keeps lockstep the twin of bench-sim, whose drops (and bench-identify's replay of a log)
  # apply a command from its tick's start; 0.0002 models the measured transport (docs/performance.md)
  command_delay_s: 0.0
  clock_ppm: 0.0       # the simulated rig's sampling clock error (real time; tests a drifting rig)
rig: null              # the controller's model of the rig (null = same as the plant's)
calibration: null      # drivers' default calibration
loop:
  rate_hz: 1000
  lockstep: false      # --lockstep: in-process plant on a virtual bus, simulated time
  spin_us: 200
  trigger: sample       # sample: the cycle starts on a complete sample; clock: on its own deadlines
  sample_watchdog_share: 0.5  # a sample this share of a period past its expected time is late
  duration_s: 1.5      # logged after release
  settle_s: 1.0
  status_hz: 10
realtime:
  priority: 50         # SCHED_FIFO priority of the loop (0 = off); warned about when refused
  cpus: []
  mlockall: false
  gc_freeze: true
run:
  controller: passive
  actuator: semi-active
  out_dir: runs
  confirm_arm: false
  real_rig: false
preflight:
  window_s: 0.2
  min_rate_fraction: 0.8
  tare_tol_mps2: 1.0     # |reading - g| at rest
  tare_force_tol_N: 500.0
  top_out_max_m: 0.003
  valve_test_mA: 20.0
  valve_echo_tol_mA: 2.0
  valve_echo_timeout_s: 0.2
  max_drop_m: 0.76
faults:
  # The simulated plant is a Python process sharing 2 cores with the loop (and whatever else runs):
  # it can stall for a few ms. 10 ms of silence is a fault here; the lab config keeps 3 cycles.
  # Cycles of loop.rate_hz, these two at 1 kHz: a config at another rate that leaves them here,
  # and a run at another rate (--rate), keep their time (50 and 125 cycles at 5 kHz).
  sensor_timeout_cycles: 10
  overrun_budget: 25   # missed cycles allowed while controlling (lab: 5), same reason
  stale_cycles: 3
  crc_errors_max: 2
  unknown_ids_max: 20
  tx_refusals_max: 2   # consecutive cycles the bus refused the VALVE_CMD (ENOBUFS) -> TX_REFUSED
  degraded_lvdt: false # true: the LVDT alone lost, laws that need no stroke go on (bench/degraded.py)
  inject: []           # NAME[:ARG][@t=T], bench/faults.py
log:
  queue_size: 50000
  flush_ms: 50
  # SCHED_FIFO of the log's writer thread with a real-time loop (0 = normal), kept under the
  # loop's and the plant process's, whose ticks stand for the rig's sampling (the queue is its
  # slack): one under the lower of them if it is not
  priority: 30
  raw_frames: true
controller: {}         # over controller/defaults.yaml (validated by the controller's schema)
