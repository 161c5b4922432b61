//! Generates the Rust bindings of our MAVLink dialect (mavarm.xml, which includes common.xml,
//! standard.xml and minimal.xml from the same directory) into OUT_DIR with mavlink-bindgen. The
//! standard definitions are vendored here: no network at build time.

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let manifest_dir = match std::env::var("CARGO_MANIFEST_DIR") {
        Ok(d) => PathBuf::from(d),
        Err(e) => {
            eprintln!("CARGO_MANIFEST_DIR not set: {e}");
            return ExitCode::FAILURE;
        }
    };
    let out_dir = match std::env::var("OUT_DIR") {
        Ok(d) => PathBuf::from(d),
        Err(e) => {
            eprintln!("OUT_DIR not set: {e}");
            return ExitCode::FAILURE;
        }
    };
    let dialects = manifest_dir;
    for file in ["mavarm.xml", "common.xml", "standard.xml", "minimal.xml"] {
        println!("cargo:rerun-if-changed={}", dialects.join(file).display());
    }
    println!("cargo:rerun-if-changed=build.rs");
    // The generated code has `cfg(feature = ...)` gates for options we do not enable.
    println!("cargo::rustc-check-cfg=cfg(feature, values(\"serde\", \"arbitrary\", \"ts-rs\"))");

    let definitions = mavlink_bindgen::XmlDefinitions::Files(vec![dialects.join("mavarm.xml")]);
    if let Err(e) = mavlink_bindgen::generate(definitions, &out_dir) {
        eprintln!("mavlink-bindgen failed on dialects/mavarm.xml: {e}");
        return ExitCode::FAILURE;
    }
    // The generated file starts with inner attributes, so it must be a module file of its own
    // (not `include!`d into a block): declare it with an absolute #[path].
    let generated = out_dir.join("mavarm.rs");
    let wrapper = format!(
        "/// Generated bindings of `dialects/mavarm.xml` (with common.xml, standard.xml, minimal.xml).\n\
         #[allow(non_camel_case_types, non_snake_case, unexpected_cfgs, unused_imports, unused_qualifications, missing_docs, clippy::all, clippy::pedantic)]\n\
         #[path = {:?}]\n\
         pub mod dialect;\n",
        generated.display().to_string()
    );
    if let Err(e) = std::fs::write(out_dir.join("dialect_mod.rs"), wrapper) {
        eprintln!("cannot write dialect_mod.rs in OUT_DIR: {e}");
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}
