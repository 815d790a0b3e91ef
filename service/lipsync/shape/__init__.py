"""shape package."""
