"""Environment physics: disturbances, photometry, LGS spacecraft motion, telescope model, PSDs (ROS-free)."""
