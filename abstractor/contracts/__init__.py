"""The small contract of each plugin kind. Import the one you implement from its module."""
