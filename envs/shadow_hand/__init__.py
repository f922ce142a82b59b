"""Shadow Hand."""
