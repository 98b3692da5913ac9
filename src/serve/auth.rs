//! Optional API keys (`--api-keys-file`): one key per line (blank lines and `#` comments ignored), presented as
//! `Authorization: Bearer <key>` over REST and as the `authorization` metadata over gRPC. Keys are compared by
//! their SHA-256 in constant time, against every key, so that neither the time nor the key's position tells an
//! attacker anything. The file is read again on SIGHUP (`reload`); a file that cannot be read then leaves the old
//! keys in force.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::serve::reload::Reload;

/// The keys in force; `None` when the server runs without keys.
#[derive(Clone, Default)]
pub struct ApiKeys {
    keys: Option<Arc<RwLock<Vec<[u8; 32]>>>>,
}

/// The refusal both transports answer when a key is missing or unknown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    #[error("this server needs an API key: send `Authorization: Bearer <key>` (gRPC: `authorization` metadata)")]
    Missing,
    #[error("the API key sent is not one of this server's keys")]
    Unknown,
}

impl AuthError {
    pub const CODES: &'static [&'static str] = &["api_key_missing", "api_key_unknown"];

    pub fn code(&self) -> &'static str {
        match self {
            AuthError::Missing => Self::CODES[0],
            AuthError::Unknown => Self::CODES[1],
        }
    }
}

impl ApiKeys {
    /// No keys: every request is let in.
    pub fn none() -> Self {
        ApiKeys { keys: None }
    }

    /// The keys of `path`, read again on every `reload`.
    pub fn from_file(path: &Path, reload: &Reload) -> anyhow::Result<Self> {
        let keys = Arc::new(RwLock::new(read_keys(path)?));
        tracing::info!(keys = keys.read().map(|k| k.len()).unwrap_or(0), file = %path.display(), "API keys loaded");
        let mut generation = reload.subscribe();
        let (shared, path): (_, PathBuf) = (keys.clone(), path.to_path_buf());
        tokio::spawn(async move {
            while generation.changed().await.is_ok() {
                match read_keys(&path) {
                    Ok(fresh) => {
                        tracing::info!(keys = fresh.len(), file = %path.display(), "API keys reloaded");
                        if let Ok(mut k) = shared.write() {
                            *k = fresh;
                        }
                    }
                    Err(e) => tracing::error!(error = %format!("{e:#}"), "API keys not reloaded; the previous keys stay in force"),
                }
            }
        });
        Ok(ApiKeys { keys: Some(keys) })
    }

    pub fn enabled(&self) -> bool {
        self.keys.is_some()
    }

    /// Checks the value of an `Authorization` header (or gRPC metadata), `None` when absent.
    pub fn check(&self, authorization: Option<&[u8]>) -> Result<(), AuthError> {
        let Some(keys) = &self.keys else { return Ok(()) };
        let presented = authorization.and_then(bearer).ok_or(AuthError::Missing)?;
        let digest: [u8; 32] = Sha256::digest(presented).into();
        let keys = keys.read().map_err(|_| AuthError::Unknown)?;
        let found = keys.iter().fold(subtle::Choice::from(0), |acc, k| acc | k.ct_eq(&digest));
        if bool::from(found) {
            Ok(())
        } else {
            Err(AuthError::Unknown)
        }
    }
}

/// The token of `Bearer <token>` (scheme case-insensitive, as RFC 7235 has it).
fn bearer(value: &[u8]) -> Option<&[u8]> {
    let (scheme, token) = value.split_at_checked(7)?;
    (scheme.eq_ignore_ascii_case(b"bearer ") && !token.is_empty()).then(|| token.trim_ascii())
}

fn read_keys(path: &Path) -> anyhow::Result<Vec<[u8; 32]>> {
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("cannot read the API keys file {}: {e}", path.display()))?;
    let keys: Vec<[u8; 32]> =
        text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(|k| Sha256::digest(k.as_bytes()).into()).collect();
    anyhow::ensure!(!keys.is_empty(), "the API keys file {} has no keys (one per line); without keys, leave --api-keys-file out", path.display());
    Ok(keys)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(lines: &str) -> ApiKeys {
        let digests = lines.lines().map(|k| Sha256::digest(k.as_bytes()).into()).collect();
        ApiKeys { keys: Some(Arc::new(RwLock::new(digests))) }
    }

    #[test]
    fn only_a_listed_key_as_a_bearer_token_gets_in() {
        let k = keys("alpha\nbeta");
        assert_eq!(k.check(Some(b"Bearer beta")), Ok(()));
        assert_eq!(k.check(Some(b"bearer alpha")), Ok(()));
        assert_eq!(k.check(Some(b"Bearer gamma")), Err(AuthError::Unknown));
        assert_eq!(k.check(Some(b"Bearer ")), Err(AuthError::Missing));
        assert_eq!(k.check(Some(b"Basic YWxwaGE6")), Err(AuthError::Missing));
        assert_eq!(k.check(Some(b"beta")), Err(AuthError::Missing));
        assert_eq!(k.check(None), Err(AuthError::Missing));
        assert_eq!(ApiKeys::none().check(None), Ok(()));
    }

    #[test]
    fn the_file_skips_comments_and_blank_lines_and_refuses_to_be_empty() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(&path, "# ops team\n\n  k1  \nk2\n").unwrap();
        assert_eq!(read_keys(&path).unwrap().len(), 2);
        std::fs::write(&path, "# nothing\n\n").unwrap();
        assert!(read_keys(&path).unwrap_err().to_string().contains("has no keys"));
    }
}
