//! The PostgreSQL store's schema: the SQL files of `migrations/`, built into the binary and
//! applied in order at start, each once, its version recorded in `chs_migrations`.
//!
//! Exists so that a database is brought to the schema this build writes without a separate
//! tool, and so that several nodes starting at once against one database migrate it once:
//! the whole run holds a transaction-scoped advisory lock. A database migrated by a newer
//! chs (a version this build does not know) is refused, never written.

use super::error_chain::chain;
use crate::session::store::backend::StoreError;
use tokio_postgres::Client;

/// `(version, file, SQL)`, in order. A new migration is a new file and a new line here;
/// a shipped file is never edited.
pub const MIGRATIONS: &[(i32, &str, &str)] = &[
    (
        1,
        "0001_sessions.sql",
        include_str!("../../../../migrations/0001_sessions.sql"),
    ),
    (
        2,
        "0002_leases.sql",
        include_str!("../../../../migrations/0002_leases.sql"),
    ),
    (
        3,
        "0003_nodes.sql",
        include_str!("../../../../migrations/0003_nodes.sql"),
    ),
    (
        4,
        "0004_incarnations.sql",
        include_str!("../../../../migrations/0004_incarnations.sql"),
    ),
];

/// The advisory lock key migrations hold ("chs mig" in ASCII).
const LOCK: i64 = 0x0063_6873_206d_6967;

/// The latest version this build knows.
pub fn latest() -> i32 {
    MIGRATIONS.last().map_or(0, |m| m.0)
}

/// Brings the database to [`latest`]; returns the versions it applied.
pub async fn apply(client: &mut Client) -> Result<Vec<i32>, StoreError> {
    let sql = |what: &'static str| {
        move |e: tokio_postgres::Error| {
            StoreError(format!("migrating the schema ({what}): {}", chain(&e)))
        }
    };
    let tx = client.transaction().await.map_err(sql("begin"))?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&LOCK])
        .await
        .map_err(sql("lock"))?;
    tx.batch_execute(
        "CREATE TABLE IF NOT EXISTS chs_migrations (
             version    integer PRIMARY KEY,
             name       text NOT NULL,
             applied_at timestamptz NOT NULL DEFAULT now())",
    )
    .await
    .map_err(sql("chs_migrations"))?;
    let done: Vec<i32> = tx
        .query("SELECT version FROM chs_migrations ORDER BY version", &[])
        .await
        .map_err(sql("read versions"))?
        .iter()
        .map(|r| r.get(0))
        .collect();
    if let Some(&newest) = done.iter().max() {
        if newest > latest() {
            return Err(StoreError(format!(
                "the database has schema version {newest}, and this chs knows versions up to \
                 {}: serve it with the chs that migrated it, or use another database",
                latest()
            )));
        }
    }
    let mut applied = Vec::new();
    for (version, name, body) in MIGRATIONS {
        if done.contains(version) {
            continue;
        }
        tx.batch_execute(body)
            .await
            .map_err(|e| StoreError(format!("migration {name} failed: {}", chain(&e))))?;
        tx.execute(
            "INSERT INTO chs_migrations (version, name) VALUES ($1, $2)",
            &[version, name],
        )
        .await
        .map_err(sql("record version"))?;
        applied.push(*version);
    }
    tx.commit().await.map_err(sql("commit"))?;
    Ok(applied)
}

#[cfg(test)]
mod tests {
    #[test]
    fn versions_are_numbered_in_order_and_named_by_their_files() {
        for (i, (v, name, body)) in super::MIGRATIONS.iter().enumerate() {
            assert_eq!(*v as usize, i + 1);
            assert!(name.starts_with(&format!("{v:04}_")), "{name}");
            assert!(!body.trim().is_empty());
        }
    }
}
