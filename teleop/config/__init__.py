"""Configuration: scenario files (`scenario`), the assembled run (`system`), the stability conditions (35) (`stability`)."""
