"""Pure control logic: values in, values out. No I/O, no clocks, no CAN."""
