"""The in-process runner (`inprocess`), the networks it decides and keeps (`networks`), calls side by side in threads (`concurrency`)."""
