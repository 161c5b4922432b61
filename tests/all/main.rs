//! The mavarm crate's integration tests in one binary (one link instead of one per file): the
//! command line, the shipped configurations, the model against references and invariants, the
//! flight recorder. The allocation tests stay binaries of their own (each installs a counting
//! global allocator, which must not see other tests' threads).

mod common;
mod model_common;

mod arm_configs;
mod cli_config;
mod cli_model;
mod control_props;
mod decode_bpl;
mod decode_dxl;
mod link_component;
mod link_params_cli;
mod model_hydro;
mod model_props;
mod model_reach;
mod recorder_tlog;
