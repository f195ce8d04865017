"""Model backends of the workers: detectors, segmenters, editors (one small interface each)."""
