//! Puts memory.x on the linker search path for cortex-m-rt's link.x, links defmt's table, and
//! compiles the host-link signing key into the image.
//!
//! The key comes from the key file named by `CRITTER_KEY_FILE` (an absolute path; `critter
//! keys new FILE` writes one). The public development key (firmware/app/dev-key.txt) is refused,
//! whether by default or named as the key file, unless `CRITTER_ALLOW_DEV_KEY=1` says that this
//! image is for a bench, never for a robot: anyone can sign commands with it. `make flash`
//! passes `KEY_FILE=...` on as `CRITTER_KEY_FILE`.
use std::{env, fs, path::PathBuf, process};

use critter_protocol::auth::Key;

const DEV_KEY_PATH: &str = "../../app/dev-key.txt";

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    process::exit(1);
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("memory.x is next to build.rs");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg-bins=-Tdefmt.x");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed={DEV_KEY_PATH}");
    println!("cargo:rerun-if-env-changed=CRITTER_KEY_FILE");
    println!("cargo:rerun-if-env-changed=CRITTER_ALLOW_DEV_KEY");

    let dev_text =
        fs::read_to_string(DEV_KEY_PATH).expect("the development key file is in the repository");
    let dev_key = Key::parse(&dev_text).expect("the development key file parses");
    let allow_dev = env::var("CRITTER_ALLOW_DEV_KEY").is_ok_and(|v| v == "1");
    let key = match env::var_os("CRITTER_KEY_FILE").filter(|p| !p.is_empty()) {
        Some(path) => {
            let path = PathBuf::from(path);
            if !path.is_absolute() {
                fail(&format!(
                    "CRITTER_KEY_FILE={} is relative; give the key file's absolute path",
                    path.display()
                ));
            }
            println!("cargo:rerun-if-changed={}", path.display());
            let text = fs::read_to_string(&path).unwrap_or_else(|e| {
                fail(&format!(
                    "cannot read the key file {}: {e}; `critter keys new FILE` writes one",
                    path.display()
                ))
            });
            Key::parse(&text).unwrap_or_else(|e| {
                fail(&format!(
                    "the key file {} is not a key ({e}); `critter keys new FILE` writes one",
                    path.display()
                ))
            })
        }
        None if allow_dev => dev_key.clone(),
        None => fail(
            "no host-link signing key for the board image: build with CRITTER_KEY_FILE=/abs/path \
             (make flash KEY_FILE=PATH; `critter keys new PATH` writes a key), or with \
             CRITTER_ALLOW_DEV_KEY=1 for a bench board that may take the public development key",
        ),
    };
    let is_dev = key.as_bytes() == dev_key.as_bytes();
    if is_dev && !allow_dev {
        fail(
            "the key file holds the public development key, which anyone can sign with; write the \
             robot's own with `critter keys new PATH`, or set CRITTER_ALLOW_DEV_KEY=1 for a bench board",
        );
    }
    let bytes: Vec<String> = key
        .as_bytes()
        .iter()
        .map(|b| format!("0x{b:02x}"))
        .collect();
    let source = format!(
        "/// The host-link signing key compiled in by build.rs.\n\
         pub const KEY_BYTES: [u8; 32] = [{}];\n\
         /// Whether it is the public development key (allowed by CRITTER_ALLOW_DEV_KEY=1).\n\
         pub const IS_DEV_KEY: bool = {is_dev};\n",
        bytes.join(", ")
    );
    fs::write(out.join("key.rs"), source).expect("OUT_DIR is writable");
}
