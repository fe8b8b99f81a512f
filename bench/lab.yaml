# bench-run on the real rig: SocketCAN can0, no simulated plant. Arming asks for confirmation
# (bench-run --yes skips it). Bring the interface up first:
#   sudo ip link set can0 up type can bitrate 1000000
bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000
plant: null
rig: null              # set to the rig file measured on this bench (masses, stiffnesses, valve)
calibration: null      # set to the sensor calibration file of this bench
loop:
  rate_hz: 1000
  lockstep: false
  duration_s: 1.5
realtime:
  priority: 80         # needs CAP_SYS_NICE or an rtprio limit (deploy/ sets it up)
  cpus: [1]
  mlockall: true
  gc_freeze: true
run:
  controller: pid-mq
  actuator: semi-active
  out_dir: runs
  confirm_arm: true
  real_rig: true
preflight:
  window_s: 0.5
  max_drop_m: 0.76
faults:
  sensor_timeout_cycles: 3
  overrun_budget: 5
