//! The binary's account, token and certificate commands (`sixthfinger user|token|cert …`).
//! They work on the database of a running service too: every check the service makes reads
//! the database, so a change takes effect at once.

use anyhow::Context;
use clap::{Args, Subcommand};
use sixthfinger::auth::audit_chain::NewAudit;
use sixthfinger::auth::{Accounts, Role};
use sixthfinger::config::Config;
use sixthfinger::store::Store;
use std::io::BufRead;
use std::path::PathBuf;

/// Which service's database: the same `--config` / `--data-dir` as `serve`.
#[derive(Args, Clone)]
pub struct DbArgs {
    /// TOML configuration file of the service.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Folder of the database, overriding `server.data_dir`.
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
}

impl DbArgs {
    fn service_config(&self) -> anyhow::Result<Config> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        if let Some(dir) = &self.data_dir {
            config.server.data_dir = dir.clone();
        }
        Ok(config)
    }
}

#[derive(Subcommand)]
pub enum UserCommand {
    /// Add an account. The password is asked for on the terminal, or read from standard input.
    Add {
        name: String,
        #[arg(long, value_parser = parse_role)]
        role: Role,
        /// Read the password from the first line of standard input (for scripts).
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        db: DbArgs,
    },
    /// List the accounts.
    List {
        #[command(flatten)]
        db: DbArgs,
    },
    /// Remove an account; its sessions end at once.
    Remove {
        name: String,
        #[command(flatten)]
        db: DbArgs,
    },
    /// Set an account's password; its sessions end at once.
    Passwd {
        name: String,
        #[arg(long)]
        password_stdin: bool,
        #[command(flatten)]
        db: DbArgs,
    },
}

#[derive(Subcommand)]
pub enum TokenCommand {
    /// Add an API token for a script (`Authorization: Bearer TOKEN`); the token is printed once,
    /// as the last line of output.
    Add {
        name: String,
        #[arg(long, value_parser = parse_role)]
        role: Role,
        /// Days the token works (default: until it is revoked).
        #[arg(long, value_name = "DAYS")]
        expires_days: Option<u32>,
        #[command(flatten)]
        db: DbArgs,
    },
    /// List the tokens (never their secrets), with their owner and expiry; a token whose
    /// owner's account was removed is marked orphaned.
    List {
        #[command(flatten)]
        db: DbArgs,
    },
    /// Revoke a token; it stops working at once.
    Revoke {
        name: String,
        #[command(flatten)]
        db: DbArgs,
    },
}

#[derive(Subcommand)]
pub enum CertCommand {
    /// Write a self-signed certificate and key (PEM) for the clinic's names and addresses, and
    /// print the config lines that use them.
    SelfSigned {
        /// A name or address browsers use for this service (repeat for several).
        #[arg(long = "host", value_name = "NAME", required = true)]
        hosts: Vec<String>,
        /// Folder for cert.pem and key.pem.
        #[arg(long, value_name = "DIR", default_value = "data/tls")]
        out: PathBuf,
        /// Days the certificate is valid (browsers refuse more than 825).
        #[arg(long, default_value_t = 825, value_parser = clap::value_parser!(u32).range(1..=825))]
        days: u32,
    },
}

#[derive(Subcommand)]
pub enum AuditCommand {
    /// Check that no line of the audit log was changed or removed since it was written: each
    /// line's hash must follow from its fields and the line before it. Names the first broken
    /// line and exits non-zero.
    Verify {
        #[command(flatten)]
        db: DbArgs,
    },
}

fn parse_role(s: &str) -> Result<Role, String> {
    s.parse()
}

/// Who made a change on the command line, for the audit log: the user of the process's real
/// uid (the environment's `$USER` can say anything), and who ran `sudo` where root did it.
fn cli_actor() -> String {
    // SAFETY: getuid(2) always succeeds.
    let uid = unsafe { libc::getuid() };
    let name = user_name(uid).unwrap_or_else(|| format!("uid {uid}"));
    match std::env::var("SUDO_USER") {
        Ok(by) if uid == 0 && !by.is_empty() => format!("cli:{name} (sudo from {by})"),
        _ => format!("cli:{name}"),
    }
}

/// The account name of `uid` in the password database.
fn user_name(uid: libc::uid_t) -> Option<String> {
    let mut buffer = vec![0 as libc::c_char; 4096];
    let mut entry: libc::passwd = unsafe { std::mem::zeroed() };
    let mut found: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: getpwuid_r writes the entry and its strings into `entry` and `buffer`, which
    // outlive the read of `pw_name` below; `found` is null unless the entry was found.
    let r = unsafe { libc::getpwuid_r(uid, &mut entry, buffer.as_mut_ptr(), buffer.len(), &mut found) };
    if r != 0 || found.is_null() {
        return None;
    }
    // SAFETY: pw_name points into `buffer`, a NUL-terminated string.
    Some(unsafe { std::ffi::CStr::from_ptr(entry.pw_name) }.to_string_lossy().into_owned())
}

/// `sixthfinger audit verify`: checks the audit log's chain of hashes.
pub fn audit(command: AuditCommand) -> anyhow::Result<()> {
    let AuditCommand::Verify { db } = command;
    runtime()?.block_on(async {
        let (store, accounts) = open(&db).await?;
        let check = accounts.verify_audit().await?;
        store.close().await;
        if check.unchained > 0 {
            println!("{} line(s) at the start were written before the log was chained: not checked", check.unchained);
        }
        match check.broken {
            None => {
                println!(
                    "the audit log is intact: {} chained line(s), each following from the one before",
                    check.chained
                );
                Ok(())
            }
            Some(id) => anyhow::bail!(
                "the audit log is broken at line #{id}: its hash does not follow from its fields and the line \
                 before it, so it, or a line before it, was changed or removed after it was written \
                 ({} line(s) before it are intact). Keep this database as evidence and restore a backup",
                check.chained
            ),
        }
    })
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().context("cannot start the async runtime")
}

async fn open(db: &DbArgs) -> anyhow::Result<(Store, Accounts)> {
    let path = db.service_config()?.database_path();
    let store = Store::attach(&path).await.with_context(|| format!("cannot open the database {}", path.display()))?;
    let accounts = sixthfinger::auth::Accounts::of(&store);
    Ok((store, accounts))
}

async fn audit_line(accounts: &Accounts, action: &str, detail: String) -> anyhow::Result<()> {
    let entry = NewAudit {
        actor: cli_actor(),
        role: None,
        address: "local".into(),
        action: action.into(),
        detail,
        status: None,
    };
    accounts.audit(entry).await.context("the change was made, but the audit log could not be written")
}

/// A new password: the first line of standard input, or asked twice on the terminal.
fn read_password(from_stdin: bool, name: &str) -> anyhow::Result<String> {
    if from_stdin {
        let mut line = String::new();
        std::io::stdin().lock().read_line(&mut line).context("cannot read the password from standard input")?;
        return Ok(line.trim_end_matches(['\n', '\r']).to_string());
    }
    let first = rpassword::prompt_password(format!("New password for {name}: "))
        .context("cannot read a password from the terminal (use --password-stdin in scripts)")?;
    let again = rpassword::prompt_password("Again: ")?;
    if first != again {
        anyhow::bail!("the two passwords differ; nothing was changed");
    }
    Ok(first)
}

fn when(ms: Option<i64>) -> String {
    ms.map(|ms| format!("{}", ms / 1000)).map(|s| format!("unix {s}")).unwrap_or_else(|| "never".into())
}

pub fn user(command: UserCommand) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        match command {
            UserCommand::Add { name, role, password_stdin, db } => {
                let password = read_password(password_stdin, &name)?;
                let (store, accounts) = open(&db).await?;
                accounts.add_user(&name, role, Some(&password)).await?;
                audit_line(&accounts, "user add", format!("added account {name} ({role})")).await?;
                store.close().await;
                println!("added {name} ({role})");
            }
            UserCommand::List { db } => {
                let (store, accounts) = open(&db).await?;
                let users = accounts.users().await?;
                if users.is_empty() {
                    println!("no accounts yet: start the service and open the first-run link it prints, or `sixthfinger user add NAME --role admin`");
                }
                for u in users {
                    let pw = if u.has_password { "" } else { ", no password yet" };
                    println!("{:24} {:10} {} session(s){pw}", u.username, u.role, u.sessions);
                }
                store.close().await;
            }
            UserCommand::Remove { name, db } => {
                let (store, accounts) = open(&db).await?;
                accounts.remove_user(&name).await?;
                audit_line(&accounts, "user remove", format!("removed account {name}")).await?;
                store.close().await;
                println!("removed {name}; their sessions have ended");
            }
            UserCommand::Passwd { name, password_stdin, db } => {
                let password = read_password(password_stdin, &name)?;
                let (store, accounts) = open(&db).await?;
                accounts.set_password(&name, &password, None).await?;
                audit_line(&accounts, "user passwd", format!("set the password of {name}")).await?;
                store.close().await;
                println!("set the password of {name}; their sessions have ended");
            }
        }
        Ok(())
    })
}

pub fn token(command: TokenCommand) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        match command {
            TokenCommand::Add { name, role, expires_days, db } => {
                let (store, accounts) = open(&db).await?;
                let secret = accounts.add_token(&name, role, &cli_actor(), expires_days).await?;
                audit_line(&accounts, "token add", format!("added token {name} ({role})")).await?;
                store.close().await;
                eprintln!("added token {name} ({role}); it is shown once, on the next line, and stored only hashed:");
                println!("{secret}");
            }
            TokenCommand::List { db } => {
                let (store, accounts) = open(&db).await?;
                let tokens = accounts.tokens().await?;
                if tokens.is_empty() {
                    println!("no tokens: add one with `sixthfinger token add NAME --role ROLE`");
                }
                for t in tokens {
                    let owner = t.owner.as_deref().unwrap_or("(no owner)");
                    let expires = t.expires_at_ms.map(|ms| format!(", expires {}", when(Some(ms)))).unwrap_or_default();
                    let orphaned = if t.orphaned { ", ORPHANED: its owner's account was removed" } else { "" };
                    println!(
                        "{:24} {:10} owner {owner}, last used {}{expires}{orphaned}",
                        t.name,
                        t.role,
                        when(t.last_used_ms)
                    );
                }
                store.close().await;
            }
            TokenCommand::Revoke { name, db } => {
                let (store, accounts) = open(&db).await?;
                accounts.revoke_token(&name).await?;
                audit_line(&accounts, "token revoke", format!("revoked token {name}")).await?;
                store.close().await;
                println!("revoked {name}");
            }
        }
        Ok(())
    })
}

pub fn cert(command: CertCommand) -> anyhow::Result<()> {
    let CertCommand::SelfSigned { hosts, out, days } = command;
    let mut params = rcgen::CertificateParams::new(hosts.clone()).context("a --host is not a valid name")?;
    params.distinguished_name.push(rcgen::DnType::CommonName, hosts[0].clone());
    params.distinguished_name.push(rcgen::DnType::OrganizationName, "sixthfinger clinic certificate");
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::hours(1);
    params.not_after = now + time::Duration::days(days as i64);
    let key = rcgen::KeyPair::generate().context("cannot make a key pair")?;
    let cert = params.self_signed(&key).context("cannot sign the certificate")?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let (cert_path, key_path) = (out.join("cert.pem"), out.join("key.pem"));
    std::fs::write(&cert_path, cert.pem()).with_context(|| format!("cannot write {}", cert_path.display()))?;
    write_private(&key_path, &key.serialize_pem())?;
    println!("wrote {} and {} (valid {days} days for {})", cert_path.display(), key_path.display(), hosts.join(", "));
    println!("use them in the service's config:");
    println!("[server]");
    println!("tls_cert = {:?}", absolute(&cert_path));
    println!("tls_key = {:?}", absolute(&key_path));
    println!("hosts = {:?}", hosts);
    println!("and let each browser trust cert.pem (see docs/access.md)");
    Ok(())
}

fn absolute(p: &std::path::Path) -> String {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf()).display().to_string()
}

/// Writes a file only its owner may read, also over a wider one.
fn write_private(path: &std::path::Path, text: &str) -> anyhow::Result<()> {
    sixthfinger::private_files::write_private(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}
