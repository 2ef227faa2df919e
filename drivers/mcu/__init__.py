"""The MCU serial protocol (pure codec) and the link that owns the port."""
