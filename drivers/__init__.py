"""The hardware edge: MCU serial link, cameras, and the simulator that speaks the same protocols."""
