//! Writes the golden vectors and the host-link fuzz seeds:
//! `cargo run -p critter-protocol --features std --bin protocol-vectors [DIR]`
//! (DIR defaults to `protocol/vectors`; the seeds go to `protocol/fuzz/seeds/link_decoder`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn write_all(dir: &Path, files: Vec<(String, Vec<u8>)>) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let dir = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/vectors")));
    let vectors = critter_protocol::vectors::generate()
        .into_iter()
        .map(|(name, text)| (name.to_string(), text.into_bytes()))
        .collect();
    let seeds_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/link_decoder");
    let result = write_all(&dir, vectors)
        .and_then(|()| write_all(&seeds_dir, critter_protocol::vectors::fuzz_seeds()));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
