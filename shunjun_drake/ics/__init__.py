"""KONDO ICS 3.5 servo bus: protocol (pure bytes), pyserial bus, pty emulator, ServoInterface."""
