"""The MCU side of the hardware edge: the serial protocol (pure codec, ``protocol``), the order of
encoder reports (``sequence``), the MCU-to-host clock mapping (``clock``) and the link that owns
the port (``link``). ``docs/mcu-protocol.md`` specifies the protocol."""
