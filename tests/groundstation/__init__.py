"""Ground-station tests."""
