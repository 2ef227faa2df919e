"""Simulated robot: corridor world, differential-drive plant, MCU firmware over a pty, rendered camera."""
