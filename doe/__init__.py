"""Many scenes: studies, designs, runners, datasets, analysis and reports."""
