//! Reach Robotics serial protocol (BPL).
