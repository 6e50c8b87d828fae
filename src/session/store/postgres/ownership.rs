//! The PostgreSQL store's leases: which node may commit to a session, and how a session
//! changes hands. Kept apart from the statements that store sessions because this is the
//! part that decides who owns what in a cluster.
//!
//! Fencing (`migrations/0002_leases.sql`): each session has a lease row with an epoch. A
//! node creating a session holds epoch 1; a node taking a session (at start, or later on a
//! request) raises the epoch and only then reads the session. Every commit names the
//! epoch this node holds and locks the lease row (`FOR SHARE`) while it checks it, so a
//! commit either lands before a takeover (which waits for the lock, and the new owner then
//! reads it) or finds the epoch moved and writes nothing: a node whose lease was taken can
//! never commit to that session again (its session is then taken out of service, 503).
//!
//! Expiry (`migrations/0003_nodes.sql`): a lease names its node, and is fresh while that
//! node's row in `chs_nodes` is: each node renews its row (one statement, whatever the
//! number of sessions it holds) every [`Node::renew_every`](crate::session::store::Node::renew_every), pushing `expires_at` to the
//! database's `now()` plus [`Node::lease_ttl`](crate::session::store::Node::lease_ttl). At start a node takes the leases that name
//! it (its earlier life) and those whose node expired; on a request for a session it does
//! not hold it takes the lease only when it expired, else it names the holder
//! ([`Acquired::Elsewhere`]). A takeover is a compare-and-set on the epoch it read, so of
//! two nodes racing for one session exactly one wins. Sessions nobody asks for (a
//! simulated world stepping on its clock) are adopted by the live nodes once their node
//! has been expired for a lease more
//! ([`Backend::adopt`](crate::session::store::Backend::adopt), `FOR UPDATE SKIP LOCKED`).

use super::{Inner, StoreError};
use crate::session::store::backend::{Acquired, RawStored};
use std::collections::HashMap;
use std::time::Duration;
use tokio_postgres::Client;

/// At start: takes the leases that name this node and those whose node expired (a session
/// without a lease, from before schema 2, gets one first).
const CLAIM: &[&str] = &[
    "INSERT INTO chs_leases (session, epoch, node) SELECT id, 0, $1::text FROM chs_sessions
     ON CONFLICT (session) DO NOTHING",
    "UPDATE chs_leases l SET epoch = l.epoch + 1, node = $1::text, renewed_at = now()
     WHERE l.node = $1::text OR NOT EXISTS (
         SELECT 1 FROM chs_nodes n WHERE n.node = l.node AND n.expires_at > now())
     RETURNING l.session, l.epoch",
];
/// This node is alive, and reached at $2, for $3 more milliseconds (the database's clock).
const RENEW: &str = "INSERT INTO chs_nodes (node, address, expires_at)
    VALUES ($1::text, $2::text, now() + $3::bigint * interval '1 millisecond')
    ON CONFLICT (node) DO UPDATE SET address = EXCLUDED.address, expires_at = EXCLUDED.expires_at";
/// Who holds a session's lease, where that node is reached, and whether it is fresh.
const HOLDER: &str = "SELECT l.epoch, l.node, n.address, coalesce(n.expires_at > now(), false)
    FROM chs_leases l LEFT JOIN chs_nodes n ON n.node = l.node WHERE l.session = $1::text";
/// Takes at most $3 leases of nodes expired for more than $2 ms (rows another node is
/// taking at the same moment are skipped, so each goes to one node).
const ADOPT: &str =
    "UPDATE chs_leases l SET epoch = l.epoch + 1, node = $1::text, renewed_at = now()
    WHERE l.session IN (
        SELECT o.session FROM chs_leases o
        WHERE o.node <> $1::text AND NOT EXISTS (
            SELECT 1 FROM chs_nodes n WHERE n.node = o.node
            AND n.expires_at > now() - $2::bigint * interval '1 millisecond')
        LIMIT $3::bigint FOR UPDATE SKIP LOCKED)
    RETURNING l.session, l.epoch";
/// Takes a lease if its epoch is still the one read ($3).
const TAKE: &str = "UPDATE chs_leases SET epoch = epoch + 1, node = $1::text, renewed_at = now()
    WHERE session = $2::text AND epoch = $3::bigint RETURNING epoch";

impl Inner {
    /// The epoch this node holds for `key`.
    pub(super) fn epoch(&self, key: &str) -> Result<i64, StoreError> {
        self.epochs
            .lock()
            .ok()
            .and_then(|m| m.get(key).copied())
            .ok_or_else(|| StoreError(format!("session {key}: this node holds no lease on it")))
    }

    pub(super) fn fenced(&self, key: &str, epoch: i64) -> StoreError {
        if let Ok(mut m) = self.epochs.lock() {
            m.remove(key);
        }
        StoreError(format!(
            "session {key}: its lease was taken by another node (this node held epoch \
             {epoch}); this node commits nothing more to it"
        ))
    }

    /// At start: the leases that name this node and those of expired nodes, taken in one
    /// committed transaction on `client`, by session.
    pub(super) async fn claim(
        &self,
        client: &mut Client,
    ) -> Result<HashMap<String, i64>, StoreError> {
        let tx = client
            .transaction()
            .await
            .map_err(|e| self.failed("begin", e))?;
        tx.execute(CLAIM[0], &[&self.node.id])
            .await
            .map_err(|e| self.failed("claim leases", e))?;
        let claimed: HashMap<String, i64> = tx
            .query(CLAIM[1], &[&self.node.id])
            .await
            .map_err(|e| self.failed("claim leases", e))?
            .iter()
            .map(|r| (r.get(0), r.get(1)))
            .collect();
        tx.commit()
            .await
            .map_err(|e| self.failed("claim leases", e))?;
        Ok(claimed)
    }

    /// The statement of [`Backend::renew`](crate::session::store::Backend::renew): this
    /// node alive for `ttl_ms` more.
    pub(super) async fn renew(&self, ttl_ms: i64) -> Result<(), StoreError> {
        let c = self.conn().await?;
        let address = self.node.advertise.clone().unwrap_or_default();
        c.client
            .execute(RENEW, &[&self.node.id, &address, &ttl_ms])
            .await
            .map(drop)
            .map_err(|e| self.failed("renew the leases", e))
    }

    /// [`Backend::acquire`](crate::session::store::Backend::acquire): the holder, or the
    /// session taken over and read.
    pub(super) async fn acquire(&self, key: &str) -> Result<Acquired, StoreError> {
        let client = self.connect_raw().await?;
        let k = key.to_string();
        // Twice at most: a lost race is read again, and then names the winner.
        for _ in 0..2 {
            let Some(row) = client
                .query_opt(HOLDER, &[&k])
                .await
                .map_err(|e| self.failed("read the lease", e))?
            else {
                return Ok(Acquired::Unknown);
            };
            let (epoch, node, address, fresh): (i64, String, Option<String>, bool) =
                (row.get(0), row.get(1), row.get(2), row.get(3));
            if fresh && node != self.node.id {
                return Ok(Acquired::Elsewhere {
                    node,
                    address: address.filter(|a| !a.is_empty()),
                });
            }
            let taken = client
                .query_opt(TAKE, &[&self.node.id, &k, &epoch])
                .await
                .map_err(|e| self.failed("take the lease", e))?;
            let Some(taken) = taken else { continue };
            let epoch: i64 = taken.get(0);
            let stored = self.read_one(&client, &k).await?;
            return match stored {
                Some(st) => {
                    if let Ok(mut m) = self.epochs.lock() {
                        m.insert(k, epoch);
                    }
                    tracing::info!(session = %key, epoch, from = %node, "lease taken over");
                    Ok(Acquired::Taken(st))
                }
                None => Ok(Acquired::Unknown), // deleted meanwhile
            };
        }
        Err(StoreError(format!(
            "session {key}: its lease changed hands twice while this node read it; try again"
        )))
    }

    /// [`Backend::adopt`](crate::session::store::Backend::adopt): the leases taken, then
    /// each session read.
    pub(super) async fn adopt(
        &self,
        grace: Duration,
        max: usize,
    ) -> Result<Vec<RawStored>, StoreError> {
        let client = self.connect_raw().await?;
        let grace = i64::try_from(grace.as_millis()).unwrap_or(i64::MAX);
        let max = i64::try_from(max).unwrap_or(i64::MAX);
        let taken: Vec<(String, i64)> = client
            .query(ADOPT, &[&self.node.id, &grace, &max])
            .await
            .map_err(|e| self.failed("adopt leases", e))?
            .iter()
            .map(|r| (r.get(0), r.get(1)))
            .collect();
        let mut out = Vec::new();
        for (key, epoch) in taken {
            if let Some(st) = self.read_one(&client, &key).await? {
                if let Ok(mut m) = self.epochs.lock() {
                    m.insert(key.clone(), epoch);
                }
                out.push(st);
            }
        }
        Ok(out)
    }
}
