"""Vision: stereo sources, the ball tracker, stereo geometry, recordings, calibration and a renderer."""
