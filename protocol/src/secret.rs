//! A launch's shared secret, for a cluster that is not on TLS.
//!
//! Without TLS any local process could open a zenoh session to the launcher's port and put
//! a policy every actor takes. So each `rwm launch` without `--tls` draws a fresh secret
//! that zenoh's user/password handshake checks on every link: the launcher's router takes
//! only sessions that prove it. The launcher writes it into a folder only its user can read
//! ([`secrets_dir`], mode 0700, the file 0600), named by the port it listens on, and every
//! rwm client that connects to that port on this machine reads it there ([`find`]): processes
//! of the same user join as before, other users' processes and containers cannot. A client on
//! another machine (a cluster on `--insecure`) is given the file with `--secret-file`.
use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// The user name every rwm process presents; the secret is the password.
pub const USER: &str = "rwm";

/// This user's rwm folder for files that are not results: `$RWM_CACHE`, else
/// `$XDG_CACHE_HOME/rwm`, else `~/.cache/rwm`.
pub fn cache_dir() -> PathBuf {
    std::env::var_os("RWM_CACHE").map(PathBuf::from).unwrap_or_else(|| {
        let base = std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache"));
        base.join("rwm")
    })
}

/// The folder of the secrets: [`cache_dir`]`/secrets`.
pub fn secrets_dir() -> PathBuf {
    cache_dir().join("secrets")
}

/// The port of endpoint `e` (`proto/host:port`), if it has one.
fn port_of(e: &str) -> Option<u16> {
    e.rsplit_once(':').and_then(|(_, p)| p.parse().ok())
}

/// The secret file of a router listening on `endpoint`'s port: `tcp-<port>` (a cluster is
/// found by its port, whichever loopback name a client dials).
pub fn path_for(endpoint: &str) -> Option<PathBuf> {
    let proto = endpoint.split_once('/').map(|(p, _)| p)?;
    Some(secrets_dir().join(format!("{proto}-{}", port_of(endpoint)?)))
}

/// The secret of the cluster at `endpoint`, if a launch on this machine wrote one and this
/// user may read it.
pub fn find(endpoint: &str) -> Option<String> {
    read(&path_for(endpoint)?).ok()
}

/// Reads a secret file (`--secret-file`), naming it on failure.
pub fn read(path: &Path) -> anyhow::Result<String> {
    let s = std::fs::read_to_string(path).with_context(|| format!("cannot read the secret file {}", path.display()))?;
    let s = s.trim().to_owned();
    if s.is_empty() || s.contains(':') || s.contains('\n') {
        bail!("the secret file {} does not hold one secret (hex digits on one line)", path.display());
    }
    Ok(s)
}

/// A launch's secret on disk: the secret file clients read and the router's user/password
/// dictionary. Both are removed when it is dropped.
#[derive(Debug)]
pub struct LaunchSecret {
    /// The secret (64 hex digits, from 32 bytes of /dev/urandom).
    pub secret: String,
    /// The file clients read ([`path_for`]).
    pub file: PathBuf,
    /// zenoh's `transport/auth/usrpwd/dictionary_file` for the router.
    pub dictionary: PathBuf,
}

impl LaunchSecret {
    /// Draws a new secret for a router listening on `endpoint` and writes both files
    /// (replacing those of an earlier launch on the same port that did not clean up).
    pub fn create(endpoint: &str) -> anyhow::Result<Self> {
        let file = path_for(endpoint).with_context(|| format!("endpoint {endpoint:?} has no port"))?;
        let dir = file.parent().context("secret folder")?.to_path_buf();
        private_dir(&dir)?;
        let mut bytes = [0u8; 32];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .context("reading /dev/urandom for the launch's secret")?;
        let secret: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let dictionary = dir.join(format!("{}.users", file.file_name().context("secret file name")?.to_string_lossy()));
        write_private(&file, &secret)?;
        write_private(&dictionary, &format!("{USER}:{secret}\n"))?;
        Ok(LaunchSecret { secret, file, dictionary })
    }
}

impl Drop for LaunchSecret {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.file);
        let _ = std::fs::remove_file(&self.dictionary);
    }
}

/// Makes `dir` (and its parents) and checks that only this user can enter it: a folder
/// others can read would hand them the secret, so it is refused with the fix.
pub fn private_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let meta = std::fs::metadata(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    if meta.permissions().mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).with_context(|| {
            format!("{} is readable by others and cannot be made private (chmod 700 it)", dir.display())
        })?;
    }
    Ok(())
}

/// Writes `text` to `path` readable by its owner only (a new file, replacing an old one).
fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(text.as_bytes()).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_launch_secret_is_private_found_by_port_and_removed_after() {
        let dir = tempfile::tempdir().unwrap();
        // Only this test sets the variable in this test binary.
        std::env::set_var("RWM_CACHE", dir.path());
        let s = LaunchSecret::create("tcp/127.0.0.1:17447").unwrap();
        assert_eq!(s.secret.len(), 64);
        assert_eq!(find("tcp/localhost:17447").as_deref(), Some(s.secret.as_str()), "found by port");
        assert_eq!(find("tcp/127.0.0.1:17448"), None);
        for p in [&s.file, &s.dictionary] {
            assert_eq!(std::fs::metadata(p).unwrap().permissions().mode() & 0o077, 0, "{} is private", p.display());
        }
        let secrets = s.file.parent().unwrap().to_path_buf();
        assert_eq!(std::fs::metadata(&secrets).unwrap().permissions().mode() & 0o077, 0);
        assert_eq!(std::fs::read_to_string(&s.dictionary).unwrap(), format!("rwm:{}\n", s.secret));
        let other = LaunchSecret::create("tcp/127.0.0.1:17447").unwrap();
        assert_ne!(other.secret, s.secret, "each launch draws its own");
        drop(other);
        assert!(!s.file.exists(), "removed with the launch");
        std::fs::write(dir.path().join("bad"), "a:b").unwrap();
        assert!(read(&dir.path().join("bad")).unwrap_err().to_string().contains("does not hold one secret"));
        std::env::remove_var("RWM_CACHE");
    }
}
