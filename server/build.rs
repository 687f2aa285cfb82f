//! Compiles `proto/diar/v1/policy.proto` with the pure-Rust `protox` (no system `protoc`) and
//! writes the encoded descriptor set for server reflection.

use std::{env, path::PathBuf};

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(env::var("OUT_DIR")?);
    let proto_root = PathBuf::from(env::var("CARGO_MANIFEST_DIR")?).join("../proto");
    let fds = protox::compile(["diar/v1/policy.proto"], [&proto_root])?;
    std::fs::write(out.join("diar_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().build_server(true).build_client(true).compile_fds(fds)?;
    println!("cargo:rerun-if-changed={}", proto_root.display());
    Ok(())
}
