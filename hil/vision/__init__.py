"""Image processing: detection, calibration, imaging effects (the only owner of cv2)."""
