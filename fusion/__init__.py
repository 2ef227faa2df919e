"""Pure estimation: odometry model, EKF with parameter estimation, delayed visual updates."""
