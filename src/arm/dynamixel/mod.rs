//! ROBOTIS Dynamixel Protocol 2.0.
