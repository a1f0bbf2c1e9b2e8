"""Pictures of view spaces (matplotlib)."""
