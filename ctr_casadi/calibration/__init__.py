"""A real robot against its measurements: measured data sets, validation and calibration
of the robot's parameters on the same graph."""
