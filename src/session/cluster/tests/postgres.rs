//! The registry over a real PostgreSQL store with several nodes in one process (`bash
//! scripts/pg.sh cargo test --lib postgres`): what a node does with a session it took but
//! cannot recover, and with sessions it still holds when the store says its leases lapsed.

use super::*;
use crate::session::store::test_db::{fast, Db};
use crate::session::store::StoreAt;
use std::time::{Duration, Instant};

fn node(db: &Db, id: &str) -> Arc<Registry> {
    let at = StoreAt::Postgres(db.url.clone());
    let node = crate::session::store::Node {
        advertise: Some(format!("http://{id}.test:8080")),
        ..fast(id)
    };
    Registry::open_as(net(), Limits::default(), Some(&at), &node, true)
        .unwrap()
        .0
}

/// Waits up to `within` for `cond`.
fn eventually(within: Duration, cond: impl Fn() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < within {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

/// A node that takes a session over and cannot recover it gives its lease up: the other
/// nodes then answer it themselves (as unknown) instead of redirecting clients to the one
/// that failed it, which answers 404. (It kept the raised epoch and a fresh lease, and
/// every other node redirected to it.)
#[test]
fn postgres_a_session_no_node_can_recover_is_not_redirected_to_the_node_that_failed_it() {
    let Some(db) = Db::fresh("failedtake") else {
        return;
    };
    let id = {
        let a = node(&db, "a");
        let id = a.create(robot(), None).unwrap().id;
        a.locate(id, None).unwrap();
        id
    }; // node a is gone: it renews no more
    db.sql(&format!(
        "INSERT INTO chs_log (session, n, entry) VALUES ('{id}', 0, '\\x7b6e6f74'::bytea)"
    ));
    std::thread::sleep(Duration::from_millis(800)); // a's lease expires
    let b = node(&db, "b");
    assert_eq!(b.locate(id, None).unwrap(), Whereabouts::Unknown);
    let c = node(&db, "c");
    assert_eq!(
        c.locate(id, None).unwrap(),
        Whereabouts::Unknown,
        "node c answers it itself, not with a redirect to b"
    );
    assert_eq!(b.locate(id, None).unwrap(), Whereabouts::Unknown);
    // A node starting now reports it, as a single node would: it stops the start unless
    // told to skip it (nothing broken is forgotten).
    let at = StoreAt::Postgres(db.url.clone());
    let refused = Registry::open_as(net(), Limits::default(), Some(&at), &fast("d"), false);
    assert!(matches!(refused, Err(OpenError::Broken { ref broken, .. }) if broken.len() == 1));
}

/// When a renewal reaches the store after the leases expired there (the node paused
/// between its check and the renewal), the node lets every session go before it serves
/// again, and their WebSockets are told to connect again; the next request takes the
/// session back from the store. (The renewal succeeded, the node's clock said it was
/// fresh, and it served what it held while another node could have taken it.)
#[test]
fn postgres_a_renewal_after_the_lease_expired_lets_the_sessions_go() {
    let Some(db) = Db::fresh("lapse") else { return };
    let a = node(&db, "a");
    let h = a.create(robot(), None).unwrap();
    let gone = h.watch_gone();
    assert!(a.holds(h.id));
    // The store's clock moves past a's lease; a's own clock does not know.
    db.sql("UPDATE chs_nodes SET expires_at = now() - interval '1 second'");
    assert!(
        eventually(Duration::from_secs(2), || !a.holds(h.id)),
        "the session is let go at the next renewal"
    );
    assert!(*gone.borrow(), "its sockets are told");
    assert!(h.read(|_| ()).is_err(), "the old handle serves nothing");
    assert_eq!(
        a.locate(h.id, None).unwrap(),
        Whereabouts::Here,
        "taken back"
    );
    let back = a.get(h.id, None).unwrap();
    assert_ne!(back.fence, h.fence, "under a new epoch");
    back.read(|_| ()).unwrap();
}
