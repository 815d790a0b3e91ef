"""appearance package."""
