"""bench-identify: the rig's linear model fitted to its own drop logs (issue 13, docs/physics.md).

`logdata` reads what the rig's sensors gave and the valve commands sent (never the simulated
plant's truth), `modal` the model-free estimates, `greybox` the least-squares fit of the model's
parameters with the logged commands replayed, `output` the fitted rig YAML and the JSON report,
`plot` the validation plot; `bench/cli_identify.py` is the command.
"""
