//! The allocation tests: one binary with the counting global allocator ([`common`]). Each test
//! counts its own thread's allocations, so they run side by side.

mod common;
mod control;
mod model;
mod runtime;
