"""Files the product writes: atomic output and the joint trajectory format."""
