"""KONDO ICS 3.5 servo bus: protocol (pure bytes), serial port, pyserial bus, pty emulator, ServoInterface."""
