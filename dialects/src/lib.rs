//! The generated bindings of mavarm's MAVLink dialect, in a crate of their own: the 1.7 MB of
//! generated code builds once, without optimisation, while `mavarm` itself can be built
//! optimised in test builds. Use it as `mavarm::link::dialect`.

// `pub mod dialect;` with the generated file as its path.
include!(concat!(env!("OUT_DIR"), "/dialect_mod.rs"));
