"""swarmcov test suite; tests/reference.py holds the shared independent reference."""
