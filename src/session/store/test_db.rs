//! Test support: a throwaway PostgreSQL database on the server that `scripts/pg.sh` starts
//! (`CHS_TEST_POSTGRES`), for the store's and the cluster's tests, and nodes with short
//! leases.

use crate::session::store::Node;
use std::time::Duration;
use tokio_postgres::NoTls;

/// A throwaway database on the server `CHS_TEST_POSTGRES` names, dropped with it.
pub struct Db {
    pub base: String,
    pub name: String,
    pub url: String,
}

impl Db {
    /// `None` (the test says SKIP) without a server: run it through `bash scripts/pg.sh`,
    /// which `scripts/test.sh` requires.
    pub fn fresh(tag: &str) -> Option<Db> {
        let Ok(base) = std::env::var("CHS_TEST_POSTGRES") else {
            eprintln!("SKIP: CHS_TEST_POSTGRES is unset (run it through bash scripts/pg.sh)");
            return None;
        };
        let name = format!("chs_{tag}_{}", std::process::id());
        let (root, _) = base.rsplit_once('/').expect("a URL ending in /database");
        let db = Db {
            url: format!("{root}/{name}"),
            base,
            name,
        };
        db.admin(&format!("CREATE DATABASE {}", db.name), &db.base);
        Some(db)
    }

    /// Runs `sql` on the database at `on`.
    pub fn admin(&self, sql: &str, on: &str) {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (sql, on) = (sql.to_string(), on.to_string());
        rt.block_on(async move {
            let (c, conn) = tokio_postgres::connect(&on, NoTls).await.unwrap();
            tokio::spawn(conn);
            c.batch_execute(&sql).await.unwrap();
        })
    }

    /// Runs `sql` in this database.
    pub fn sql(&self, sql: &str) {
        self.admin(sql, &self.url)
    }
}

impl Drop for Db {
    fn drop(&mut self) {
        self.admin(
            &format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name),
            &self.base,
        );
    }
}

/// A node with short leases, for tests that wait for one to expire.
pub fn fast(id: &str) -> Node {
    Node {
        id: id.into(),
        lease_ttl: Duration::from_millis(600),
        renew_every: Duration::from_millis(200),
        ..Node::default()
    }
}
