//! `rwm credentials`: the cluster's certificate authority and each process's TLS
//! certificate (every link off loopback is mutual TLS).
//!
//! `rwm credentials init --dir D` makes the cluster CA (`D/ca.pem`, and `D/ca.key`, which
//! stays on the machine that issues). `rwm credentials issue --dir D --role R --id I`
//! writes `D/<role>-<id>/` with `ca.pem`, `cert.pem` and `key.pem`: the folder a process
//! takes with `--credentials`. The certificate's common name is `<role>/<id>`; the hosts
//! given (`--host`) go into its subject names, and the router's must name the address its
//! clients dial. `rwm launch --tls` does both for the cluster it starts.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};

/// `rwm credentials` subcommands.
#[derive(clap::Subcommand, Debug)]
pub(crate) enum CredentialsCommand {
    /// Make a new cluster CA in --dir (refuses to replace one).
    Init(InitArgs),
    /// Issue one process's certificate, signed by the CA in --dir; prints its folder.
    Issue(IssueArgs),
}

/// `rwm credentials init` flags.
#[derive(clap::Args, Debug)]
pub(crate) struct InitArgs {
    /// Folder for the CA (`ca.pem`, `ca.key`) and the credentials issued from it.
    #[arg(long)]
    pub(crate) dir: PathBuf,
    /// The cluster's name, in the CA's common name.
    #[arg(long, default_value = "default")]
    pub(crate) cluster: String,
}

/// `rwm credentials issue` flags.
#[derive(clap::Args, Debug)]
pub(crate) struct IssueArgs {
    /// Folder of the CA (`rwm credentials init --dir`).
    #[arg(long)]
    pub(crate) dir: PathBuf,
    /// The process's role: launcher (the router), actor, learner, imaginer, recorder, or
    /// observer (for `rwm metrics`).
    #[arg(long)]
    pub(crate) role: String,
    /// The process's id (its `--id`).
    #[arg(long)]
    pub(crate) id: String,
    /// Host names or IP addresses the process is reached at (repeatable; the launcher's
    /// must include the address in the clients' `--connect`). Default: 127.0.0.1, ::1,
    /// localhost. Only the launcher's certificate names hosts: every other role's is for
    /// client authentication only, which no client takes from a router.
    #[arg(long)]
    pub(crate) host: Vec<String>,
}

/// The roles a certificate may name.
pub(crate) const ROLES: [&str; 6] = ["launcher", "actor", "learner", "imaginer", "recorder", "observer"];

/// Runs `rwm credentials`.
pub(crate) fn run(cmd: CredentialsCommand) -> anyhow::Result<()> {
    match cmd {
        CredentialsCommand::Init(a) => {
            init_ca(&a.dir, &a.cluster)?;
            println!("{}", a.dir.join("ca.pem").display());
        }
        CredentialsCommand::Issue(a) => {
            let dir = issue(&a.dir, &a.role, &a.id, &a.host)?;
            println!("{}", dir.display());
        }
    }
    Ok(())
}

/// Makes the CA of cluster `cluster` in `dir`.
pub(crate) fn init_ca(dir: &Path, cluster: &str) -> anyhow::Result<()> {
    let (cert_path, key_path) = (dir.join("ca.pem"), dir.join("ca.key"));
    if cert_path.exists() || key_path.exists() {
        bail!("{} already holds a CA: issue from it, or choose another --dir", dir.display());
    }
    // Private: it holds the CA key and every issued key.
    rwm_protocol::secret::private_dir(dir)?;
    let mut params = CertificateParams::new(Vec::<String>::new())?;
    params.distinguished_name.push(DnType::CommonName, format!("rwm cluster {cluster} CA"));
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let key = KeyPair::generate()?;
    let cert = params.self_signed(&key)?;
    write_secret(&key_path, &key.serialize_pem())?;
    std::fs::write(&cert_path, cert.pem()).with_context(|| format!("cannot write {}", cert_path.display()))?;
    Ok(())
}

/// Issues the certificate of process `role`/`id` from the CA in `dir`, reached at `hosts`
/// (default: loopback); returns the folder it wrote. One issued before is kept as it is.
pub(crate) fn issue(dir: &Path, role: &str, id: &str, hosts: &[String]) -> anyhow::Result<PathBuf> {
    if !ROLES.contains(&role) {
        bail!("--role {role:?} is not one of {}", ROLES.join(", "));
    }
    rwm_protocol::keys::check_chunk("--id", id)?;
    let out = dir.join(format!("{role}-{id}"));
    if out.join("cert.pem").is_file() {
        return Ok(out);
    }
    let ca_pem = std::fs::read_to_string(dir.join("ca.pem"))
        .with_context(|| format!("no CA in {} (run `rwm credentials init --dir` first)", dir.display()))?;
    let ca_key = KeyPair::from_pem(
        &std::fs::read_to_string(dir.join("ca.key"))
            .with_context(|| format!("cannot read {}/ca.key", dir.display()))?,
    )?;
    let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_key).context("reading the CA certificate")?;
    // Only the router's certificate may serve: a child's names no host and is for client
    // authentication alone, so a stolen child key cannot pose as the launcher.
    let serves = role == "launcher";
    if !serves && !hosts.is_empty() {
        bail!(
            "--host is for the launcher's certificate only: a {role} never listens, and a certificate that names a host could pose as the cluster's router"
        );
    }
    let hosts: Vec<String> = match (serves, hosts.is_empty()) {
        (true, true) => ["127.0.0.1", "::1", "localhost"].map(String::from).to_vec(),
        _ => hosts.to_vec(),
    };
    let mut params = CertificateParams::new(hosts).context("a --host is neither an IP address nor a DNS name")?;
    params.distinguished_name.push(DnType::CommonName, common_name(role, id));
    params.extended_key_usages = if serves {
        vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth]
    } else {
        vec![ExtendedKeyUsagePurpose::ClientAuth]
    };
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &issuer)?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(out.join("ca.pem"), &ca_pem)?;
    std::fs::write(out.join("cert.pem"), cert.pem())?;
    write_secret(&out.join("key.pem"), &key.serialize_pem())?;
    Ok(out)
}

/// `(role, id)` of every certificate issued in `dir` (its `<role>-<id>` folders).
pub(crate) fn members(dir: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some((role, id)) = name.split_once('-') {
            if ROLES.contains(&role) && entry.path().join("cert.pem").is_file() {
                out.push((role.to_owned(), id.to_owned()));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The common name of process `role`/`id`'s certificate (what access control matches).
pub(crate) fn common_name(role: &str, id: &str) -> String {
    format!("{role}/{id}")
}

/// Writes a private key readable by its owner only.
fn write_secret(path: &Path, pem: &str) -> anyhow::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {} (it must not exist yet)", path.display()))?;
    f.write_all(pem.as_bytes()).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issued_credentials_are_signed_by_the_ca_and_named_by_role_and_id() {
        let dir = tempfile::tempdir().unwrap();
        init_ca(dir.path(), "t").unwrap();
        assert!(init_ca(dir.path(), "t").unwrap_err().to_string().contains("already holds a CA"));
        let out = issue(dir.path(), "actor", "a0", &[]).unwrap();
        let creds = rwm_protocol::session::Credentials::in_dir(&out);
        creds.check().unwrap();
        let cert = std::fs::read_to_string(&creds.cert).unwrap();
        let der = pem_der(&cert);
        let (_, x509) = x509_parser::parse_x509_certificate(&der).unwrap();
        let cn: Vec<&str> = x509.subject().iter_common_name().map(|c| c.as_str().unwrap()).collect();
        assert_eq!(cn, ["actor/a0"]);
        let ca = pem_der(&std::fs::read_to_string(&creds.ca).unwrap());
        let (_, ca) = x509_parser::parse_x509_certificate(&ca).unwrap();
        x509.verify_signature(Some(ca.public_key())).expect("signed by the cluster CA");
        let mode = std::fs::metadata(&creds.key).unwrap().permissions();
        assert_eq!(std::os::unix::fs::PermissionsExt::mode(&mode) & 0o077, 0, "the key is private");
        let serve = |x: &x509_parser::certificate::X509Certificate<'_>| {
            let eku = x.extended_key_usage().unwrap().unwrap().value;
            let sans = x.subject_alternative_name().unwrap().map_or(0, |s| s.value.general_names.len());
            (eku.server_auth, eku.client_auth, sans)
        };
        assert_eq!(serve(&x509), (false, true, 0), "a child's certificate cannot serve as a router's");
        let router = issue(dir.path(), "launcher", "launcher", &[]).unwrap();
        let router = pem_der(&std::fs::read_to_string(router.join("cert.pem")).unwrap());
        assert_eq!(serve(&x509_parser::parse_x509_certificate(&router).unwrap().1), (true, true, 3));
        let fresh = dir.path().join("fresh");
        init_ca(&fresh, "t").unwrap();
        let dir_mode = std::fs::metadata(&fresh).unwrap().permissions();
        assert_eq!(std::os::unix::fs::PermissionsExt::mode(&dir_mode) & 0o077, 0, "the CA folder is private");
        let host = issue(dir.path(), "actor", "a9", &["10.0.0.9".to_owned()]).unwrap_err().to_string();
        assert!(host.contains("--host is for the launcher"), "{host}");
        assert!(issue(dir.path(), "admin", "x", &[]).unwrap_err().to_string().contains("--role"));
        assert!(issue(dir.path(), "actor", "a/b", &[]).is_err(), "an id with a slash is refused");
        assert_eq!(issue(dir.path(), "actor", "a0", &[]).unwrap(), out, "issued once, then kept");
        issue(dir.path(), "learner", "learner", &[]).unwrap();
        let m = members(dir.path()).unwrap();
        let own = |r: &str, i: &str| (r.to_owned(), i.to_owned());
        assert_eq!(m, [own("actor", "a0"), own("launcher", "launcher"), own("learner", "learner")]);
    }

    fn pem_der(pem: &str) -> Vec<u8> {
        x509_parser::pem::parse_x509_pem(pem.as_bytes()).unwrap().1.contents
    }
}
