//! Compiles `proto/diar/v1/policy.proto` with the pure-Rust `protox` (no system `protoc`) into
//! client-only tonic code.

use std::{env, path::PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto_root = PathBuf::from(env::var("CARGO_MANIFEST_DIR")?).join("../proto");
    let fds = protox::compile(["diar/v1/policy.proto"], [&proto_root])?;
    tonic_prost_build::configure().build_server(false).build_client(true).compile_fds(fds)?;
    println!("cargo:rerun-if-changed={}", proto_root.display());
    Ok(())
}
