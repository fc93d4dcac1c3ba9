"""The GS3LAM SLAM system: SG-Field, tracking, expansion, mapping and the run loop."""
