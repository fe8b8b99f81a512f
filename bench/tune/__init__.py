"""bench-tune: gains and damper laws tuned over the operating envelope, and the bound no law can
beat (issue 15). scenarios -> targets -> objective -> optimise; bound; the CLI is bench/cli_tune.py."""
