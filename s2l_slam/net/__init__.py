"""ROS-free S2L-Net: model, dataset, training, range image -> scan."""
