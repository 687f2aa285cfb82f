//! The resume key and the token envelope: `MAGIC || payload || HMAC-SHA256(key, MAGIC || payload)`.

use std::fmt;
use std::path::Path;

use anyhow::{Context, bail};
use hmac::{Hmac, Mac};
use sha2::Sha256;

/// First bytes of every token (format 1).
pub const MAGIC: &[u8; 4] = b"DRT1";
/// Bytes of the tag at the end of every token.
pub const TAG_BYTES: usize = 32;
/// Fewest key bytes accepted.
pub const MIN_KEY_BYTES: usize = 32;

/// Why a token's envelope was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvelopeError {
    /// Too short, or not a token of this format.
    Malformed,
    /// The tag does not match: the token was altered, or sealed with another key.
    Forged,
}

/// The HMAC key. Never printed: `Debug` shows `ResumeKey(***)`.
#[derive(Clone)]
pub struct ResumeKey {
    mac: Hmac<Sha256>,
}

impl fmt::Debug for ResumeKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ResumeKey(***)")
    }
}

impl ResumeKey {
    /// A key from raw bytes (at least [`MIN_KEY_BYTES`]).
    pub fn new(bytes: &[u8]) -> anyhow::Result<Self> {
        if bytes.len() < MIN_KEY_BYTES {
            bail!("the resume key has {} bytes, at least {MIN_KEY_BYTES} are needed", bytes.len());
        }
        let mac = Hmac::<Sha256>::new_from_slice(bytes).context("keying HMAC-SHA256")?;
        Ok(Self { mac })
    }

    /// The key in `path`. One trailing newline (as `echo` or an editor leaves it) is not part of
    /// the key when what remains still has [`MIN_KEY_BYTES`]; so a 32-byte random key whose last
    /// byte happens to be `\n` is kept whole. The file's contents never appear in an error.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("reading the resume key file {}", path.display()))?;
        let trimmed = bytes.strip_suffix(b"\n").map(|b| b.strip_suffix(b"\r").unwrap_or(b));
        let key = trimmed.filter(|b| b.len() >= MIN_KEY_BYTES).unwrap_or(&bytes);
        Self::new(key).with_context(|| format!("the resume key file {}", path.display()))
    }

    /// `MAGIC || payload || tag`.
    pub fn seal(&self, payload: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAGIC.len() + payload.len() + TAG_BYTES);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(payload);
        let mut mac = self.mac.clone();
        mac.update(&out);
        out.extend_from_slice(&mac.finalize().into_bytes());
        out
    }

    /// The payload of a token this key sealed (the tag is compared in constant time).
    pub fn open<'t>(&self, token: &'t [u8]) -> Result<&'t [u8], EnvelopeError> {
        if token.len() < MAGIC.len() + TAG_BYTES || &token[..MAGIC.len()] != MAGIC {
            return Err(EnvelopeError::Malformed);
        }
        let (body, tag) = token.split_at(token.len() - TAG_BYTES);
        let mut mac = self.mac.clone();
        mac.update(body);
        mac.verify_slice(tag).map_err(|_| EnvelopeError::Forged)?;
        Ok(&body[MAGIC.len()..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(b: u8) -> ResumeKey {
        ResumeKey::new(&[b; 32]).unwrap()
    }

    #[test]
    fn a_sealed_payload_opens_with_its_key_only() {
        let t = key(1).seal(b"state");
        assert_eq!(key(1).open(&t).unwrap(), b"state");
        assert_eq!(key(2).open(&t), Err(EnvelopeError::Forged));
    }

    #[test]
    fn any_flipped_byte_is_refused() {
        let t = key(1).seal(b"episode state");
        for i in 0..t.len() {
            let mut bad = t.clone();
            bad[i] ^= 0x01;
            let want = if i < MAGIC.len() { EnvelopeError::Malformed } else { EnvelopeError::Forged };
            assert_eq!(key(1).open(&bad), Err(want), "byte {i}");
        }
        assert_eq!(key(1).open(&t[..t.len() - 1]), Err(EnvelopeError::Forged));
        assert_eq!(key(1).open(b"DRT1"), Err(EnvelopeError::Malformed));
        assert_eq!(key(1).open(b""), Err(EnvelopeError::Malformed));
    }

    #[test]
    fn short_keys_are_refused_and_keys_never_print() {
        assert!(ResumeKey::new(&[7; 31]).is_err());
        assert_eq!(format!("{:?}", key(9)), "ResumeKey(***)");
    }

    #[test]
    fn the_key_file_drops_one_trailing_newline() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("key");
        std::fs::write(&p, [b"k".repeat(32), b"\n".to_vec()].concat()).unwrap();
        let t = ResumeKey::load(&p).unwrap().seal(b"x");
        assert!(ResumeKey::new(&b"k".repeat(32)).unwrap().open(&t).is_ok());
        // 32 random-looking bytes ending in a newline are all key.
        let raw = [b"r".repeat(31), b"\n".to_vec()].concat();
        std::fs::write(&p, &raw).unwrap();
        let t = ResumeKey::load(&p).unwrap().seal(b"x");
        assert!(ResumeKey::new(&raw).unwrap().open(&t).is_ok());
        std::fs::write(&p, b"short\n").unwrap();
        let err = format!("{:#}", ResumeKey::load(&p).unwrap_err());
        assert!(err.contains("at least 32") && !err.contains("short"), "{err}");
    }
}
