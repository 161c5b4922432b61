//! The simulator's integration tests in one binary (one link instead of one per file): the bus
//! drivers against the emulators, the plant's physics, scenarios and reports, the vehicle over
//! MAVLink, the demos and `mavarm run` against `mavarm-sitl serve`. One module per former test
//! file. Each test that needs the machine's time takes a guard of [`realtime`] first: the
//! real-time tests run one at a time and alone, the heavy computations together, the
//! timing-bound bus tests together; the light tests run alongside anything. The Python peers
//! are in `sitl/tests/py`.

mod peers;
mod plant_common;
mod realtime;

mod alpha_bus_rate;
mod blind_contact;
mod bpl_driver;
mod bpl_semantics;
mod bpl_udp;
mod calibration;
mod demo_compare;
mod demo_e2e;
mod dxl_driver;
mod dxl_sdk;
mod grip;
mod mujoco_plant;
mod observer_plant;
mod pilot_wrong;
mod plant_force_torque;
mod plant_hold;
mod plant_physics;
mod plant_report;
mod plant_scenario;
mod run_e2e;
mod scenario_arm_override;
mod scenario_demo_alpha5;
mod vehicle_mavlink;
mod web_page;
