"""A trained model on recorded frames: reading depth folders, predicting actions, exporting the model."""
