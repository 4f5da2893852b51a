//! The host-link signing key, compiled into the image by build.rs from the key file named by
//! `CRITTER_KEY_FILE` at build time (`make flash KEY_FILE=PATH`). The public development key is
//! refused at build time unless `CRITTER_ALLOW_DEV_KEY=1` asked for a bench image; an image
//! built that way says so in its boot log.

use critter_protocol::auth::Key;

mod compiled {
    include!(concat!(env!("OUT_DIR"), "/key.rs"));
}

/// Whether the image holds the public development key.
pub const IS_DEV_KEY: bool = compiled::IS_DEV_KEY;

/// The image's key.
pub const fn key() -> Key {
    Key::from_bytes(compiled::KEY_BYTES)
}
