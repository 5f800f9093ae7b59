"""The network emulator: delay profiles, FIFO release and the proxy process."""
