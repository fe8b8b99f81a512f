"""The bench: fixed-rate loop, run state machine, config, MCAP logging, replay, reports, CLIs."""
