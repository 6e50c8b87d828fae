//! The PostgreSQL store against a real server: `bash scripts/pg.sh cargo test --lib postgres`
//! (without it, the tests that need one say SKIP).

use super::*;
use crate::session::store::test_db::{fast, Db};

/// A port nothing listens on: the error says so and names the database.
#[test]
fn an_unreachable_database_is_a_clear_error() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let e = Postgres::open(
        &format!("postgres://chs:s3cret@127.0.0.1:{port}/chs"),
        &Node::default(),
    )
    .err()
    .expect("nothing listens there");
    assert!(e.0.contains("cannot connect to PostgreSQL at"), "{e}");
    assert!(e.0.contains(&format!("127.0.0.1:{port}/chs")), "{e}");
    assert!(!e.0.contains("s3cret"), "{e}");
}

fn entry(key: &str, n: u64, fence: Fence) -> Append {
    Append {
        key: key.into(),
        n,
        bytes: format!("{{\"n\":{n}}}").into_bytes(),
        fence,
    }
}

/// A database whose default is `synchronous_commit = off` still gets durable commits:
/// every connection of the store runs with it on (fails without the startup option).
#[test]
fn postgres_commits_are_synchronous_whatever_the_database_default() {
    let Some(db) = Db::fresh("sync") else { return };
    db.admin(
        &format!("ALTER DATABASE {} SET synchronous_commit = off", db.name),
        &db.base,
    );
    let pg = Postgres::open(&db.url, &Node::default()).expect("the store opens");
    let inner = pg.inner.clone();
    let setting = pg
        .run(async move {
            let conn = inner.conn().await?;
            let row = conn
                .client
                .query_one("SHOW synchronous_commit", &[])
                .await
                .map_err(|e| StoreError(e.to_string()))?;
            Ok(row.get::<_, String>(0))
        })
        .unwrap();
    assert_eq!(
        setting, "on",
        "the store's connections commit synchronously"
    );
}

/// A write names the fence of whoever makes it: once this node took its own session back
/// (epoch 2), a write made under the fence it held before (a handle from before the
/// takeover: a waiting request, a WebSocket) is refused and writes nothing. (With the
/// epoch looked up by session key, the old write landed under the new epoch.)
#[test]
fn postgres_refuses_a_write_under_a_fence_this_node_held_before() {
    let Some(db) = Db::fresh("fence") else { return };
    let pg = Postgres::open(&db.url, &fast("a")).unwrap();
    let old = pg.create("s1", b"{}").unwrap();
    assert_eq!(old, Fence(1));
    pg.append(&entry("s1", 0, old)).unwrap();
    let Acquired::Taken(st) = pg.acquire("s1").unwrap() else {
        panic!("a lease that names this node is taken back");
    };
    assert_eq!(st.fence, Fence(2));
    let e = pg.append(&entry("s1", 1, old)).unwrap_err();
    assert!(e.0.contains("its lease was taken"), "{e}");
    assert!(
        pg.snapshot("s1", 1, b"old", old).is_ok(),
        "a no-op, not an error"
    );
    assert!(
        pg.delete("s1", old).is_err(),
        "an old fence deletes nothing"
    );
    pg.append(&entry("s1", 1, st.fence)).unwrap();
    let stored = pg.load().unwrap();
    let s1 = stored.iter().find(|s| s.key == "s1").unwrap();
    assert_eq!(s1.entries.len(), 2);
    assert!(s1.snapshot.is_none(), "the old fence wrote no snapshot");
}

/// Appends to PostgreSQL are not grouped: one that waits on a locked lease row holds up
/// no other session's (grouped, every append behind it waited up to the call timeout).
#[test]
fn postgres_appends_of_other_sessions_do_not_wait_for_a_stuck_one() {
    let Some(db) = Db::fresh("stuck") else { return };
    let store =
        crate::session::store::Store::on(Box::new(Postgres::open(&db.url, &fast("a")).unwrap()));
    let (a, b) = (uuid::Uuid::new_v4(), uuid::Uuid::new_v4());
    let rec = |id| crate::session::store::Record {
        id,
        owner: None,
        created_at: 0,
        serial: 0,
        create: serde_json::from_str(r#"{"map": {"kind": "rows", "rows": ["...."]}}"#).unwrap(),
        idempotency_key: None,
    };
    let (fa, fb) = (
        store.create(&rec(a)).unwrap(),
        store.create(&rec(b)).unwrap(),
    );
    let step = crate::session::store::Entry::Clock(chs_api::Clock {
        running: false,
        interval_ms: None,
    });
    // Session a's lease row locked by another transaction for 2 s.
    let url = db.url.clone();
    let locker = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let (mut c, conn) = tokio_postgres::connect(&url, NoTls).await.unwrap();
            tokio::spawn(conn);
            let tx = c.transaction().await.unwrap();
            tx.execute(
                "SELECT 1 FROM chs_leases WHERE session = $1::text FOR UPDATE",
                &[&a.to_string()],
            )
            .await
            .unwrap();
            tokio::time::sleep(Duration::from_secs(2)).await;
            tx.commit().await.unwrap();
        })
    });
    std::thread::sleep(Duration::from_millis(300));
    std::thread::scope(|s| {
        let stuck = s.spawn(|| store.append(a, 0, &step, fa));
        std::thread::sleep(Duration::from_millis(100));
        let t = std::time::Instant::now();
        store.append(b, 0, &step, fb).unwrap();
        assert!(
            t.elapsed() < Duration::from_millis(1200),
            "session b's append waited {:?} behind session a's",
            t.elapsed()
        );
        stuck.join().unwrap().unwrap();
    });
    locker.join().unwrap();
}

/// Two processes with one node id: the second waits for the first's row while it might
/// be a dead earlier life, and is refused, naming the id, while the first renews it; once
/// the first stops, the next one opens (after its row expired).
#[test]
fn postgres_refuses_a_second_live_process_with_the_same_node_id() {
    let Some(db) = Db::fresh("twins") else { return };
    let first = Postgres::open(&db.url, &fast("twin")).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    std::thread::scope(|s| {
        let renewing = s.spawn(|| {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                first.renew(Duration::from_millis(500)).unwrap();
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        let t = std::time::Instant::now();
        let e = Postgres::open(&db.url, &fast("twin"))
            .err()
            .expect("refused");
        assert!(e.0.contains("node id \"twin\" is in use"), "{e}");
        assert!(
            t.elapsed() >= Duration::from_millis(600),
            "it waited a lease first"
        );
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        renewing.join().unwrap();
    });
    // The first process is gone (it renews no more): a restart under the id opens once
    // its row expired, and its first renewal says the leases lapsed.
    let second = Postgres::open(&db.url, &fast("twin")).expect("opens after the expiry");
    assert_eq!(
        second.renew(Duration::from_millis(500)).unwrap(),
        Renewed::Continuously
    );
    db.sql("UPDATE chs_nodes SET expires_at = now() - interval '1 second'");
    assert_eq!(
        second.renew(Duration::from_millis(500)).unwrap(),
        Renewed::AfterALapse,
        "a renewal that reaches the store after the lease expired says so"
    );
}
