"""vtube tube model, scenario files and conversions to common_interfaces messages."""
