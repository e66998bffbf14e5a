"""Devices: serial transports, the Dynamixel servo driver, the ABB robot link, cameras."""
