"""The CAN side: DBC message map, codecs, calibration, buses, rig I/O."""
