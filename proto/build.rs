//! Compiles `diar/v1/policy.proto` and `diar/v1/resume_state.proto` (the resume token payload),
//! next to this file, with the pure-Rust `protox` (no system `protoc`): tonic code for messages
//! and both stub sets, each stub set behind its cargo feature (`client`, `server`), and the
//! encoded descriptor set for server reflection.

use std::{env, path::PathBuf};

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(env::var("OUT_DIR")?);
    let proto_root = PathBuf::from(env::var("CARGO_MANIFEST_DIR")?);
    let protos = proto_root.join("diar");
    let fds = protox::compile(["diar/v1/policy.proto", "diar/v1/resume_state.proto"], [&proto_root])?;
    std::fs::write(out.join("diar_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        .server_mod_attribute("diar.v1", r#"#[cfg(feature = "server")]"#)
        .client_mod_attribute("diar.v1", r#"#[cfg(feature = "client")]"#)
        .compile_fds(fds)?;
    println!("cargo:rerun-if-changed={}", protos.display());
    Ok(())
}
