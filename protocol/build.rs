//! Compiles `proto/rwm.proto` with protox (pure Rust, no protoc needed) into a
//! FileDescriptorSet, which is both the input of prost's code generator and the
//! schema embedded in MCAP files.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/rwm.proto");
    let fds = protox::compile(["proto/rwm.proto"], ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("rwm_descriptor.bin"), prost::Message::encode_to_vec(&fds))?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
