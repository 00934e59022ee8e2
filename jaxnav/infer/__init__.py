"""A trained model on recorded frames: reading depth folders, predicting actions, exporting the model."""

import os

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")   # before any cv2 import: EXR frames
