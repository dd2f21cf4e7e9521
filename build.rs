//! Build script: with the `realsense` feature, puts librealsense's folder into the run path of
//! every binary of this package (the program, tests, benches), so a librealsense outside the
//! loader's default folders (the project-local one of `scripts/realsense-sdk.sh`) is found at run
//! time without `LD_LIBRARY_PATH`. realsense-sys links the library but cannot do this: link
//! arguments of a dependency's build script do not reach our binaries.
//!
//! Without the feature it does nothing.

use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    if std::env::var_os("CARGO_FEATURE_REALSENSE").is_none() {
        return;
    }
    // realsense-sys fails the build with its own message when pkg-config cannot find the
    // library; here a missing pkg-config only means no run path.
    let Ok(out) = Command::new("pkg-config")
        .args(["--variable=libdir", "realsense2"])
        .output()
    else {
        return;
    };
    let libdir = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if out.status.success() && !libdir.is_empty() {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{libdir}");
    }
}
