"""The in-process runner (`inprocess`) and the Test C sweep (`sweep`)."""
