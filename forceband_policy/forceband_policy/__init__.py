"""Flow-matching transformer policy predicting 50-step action chunks [p; r6D; g; f]."""
