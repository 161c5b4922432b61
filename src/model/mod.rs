//! Arm model: kinematics, rigid-body and hydrodynamic dynamics. Pure, allocation-free per call.
