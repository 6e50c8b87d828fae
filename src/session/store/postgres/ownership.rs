//! The PostgreSQL store's leases: which node may commit to a session, and how a session
//! changes hands. Kept apart from the statements that store sessions because this is the
//! part that decides who owns what in a cluster.
//!
//! Fencing (`migrations/0002_leases.sql`): each session has a lease row with an epoch. A
//! node creating a session holds epoch 1; a node taking a session (at start, or later on a
//! request) raises the epoch and only then reads the session. Every commit names the
//! epoch its session's handle was built under ([`Fence`]: not the one the node holds
//! now, so a handle from before the node let the session go and took it back is fenced
//! too) and locks the lease row (`FOR SHARE`) while it checks it, so a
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
//!
//! Incarnations (`migrations/0004_incarnations.sql`): a node's row is renewed only by the
//! process that holds it (or taken over once it expired), so two processes started with
//! one node id cannot both hold its leases. A renewal says whether the row was still
//! fresh ([`Renewed`]): one that comes after an expiry makes the node let go of what it
//! held. A lease given up (a session no node could recover) names no node: nobody
//! redirects to a holder or adopts it; a node that starts claims it, and reports it. A node that stops gracefully
//! expires its row at once ([`Backend::retire`](crate::session::store::Backend::retire)).

use super::{Inner, Renewal, StoreError};
use crate::session::store::backend::{Acquired, Fence, RawStored, Renewed};
use std::collections::HashMap;
use std::time::Duration;
use tokio_postgres::Client;

/// At start: takes the leases that name this node and those whose node expired (a session
/// without a lease, from before schema 2, gets one first). A lease given up (it names no
/// node: a session a node could not recover) is taken too, so that a start reports it as
/// on a single node (it stops the start unless `--skip-broken`): nothing broken is
/// forgotten.
const CLAIM: &[&str] = &[
    "INSERT INTO chs_leases (session, epoch, node) SELECT id, 0, $1::text FROM chs_sessions
     ON CONFLICT (session) DO NOTHING",
    "UPDATE chs_leases l SET epoch = l.epoch + 1, node = $1::text, renewed_at = now()
     WHERE l.node = $1::text OR NOT EXISTS (
         SELECT 1 FROM chs_nodes n WHERE n.node = l.node AND n.expires_at > now())
     RETURNING l.session, l.epoch",
];
/// This node is alive, and reached at $2, for $3 more milliseconds (the database's clock),
/// renewed by incarnation $4: the row is written only when it names that incarnation or
/// has expired (`migrations/0004_incarnations.sql`). Returns whether this incarnation's
/// row was still fresh when renewed (no row: refused, another process renews it).
const RENEW: &str = "WITH before AS (
        SELECT expires_at > now() AS fresh FROM chs_nodes
        WHERE node = $1::text AND incarnation = $4::text)
    INSERT INTO chs_nodes (node, address, expires_at, incarnation)
    VALUES ($1::text, $2::text, now() + $3::bigint * interval '1 millisecond', $4::text)
    ON CONFLICT (node) DO UPDATE SET address = EXCLUDED.address,
        expires_at = EXCLUDED.expires_at, incarnation = EXCLUDED.incarnation
    WHERE chs_nodes.incarnation = EXCLUDED.incarnation OR chs_nodes.expires_at <= now()
    RETURNING coalesce((SELECT fresh FROM before), false)";
/// Node $1's row, renewed by incarnation $2, expires now (a graceful shutdown).
const RETIRE: &str = "UPDATE chs_nodes SET expires_at = now()
    WHERE node = $1::text AND incarnation = $2::text";
/// The process renewing node $1, and for how much longer (ms), when a renewal is refused.
const RENEWER: &str = "SELECT incarnation, address,
        greatest(0, extract(epoch FROM expires_at - now()) * 1000)::bigint
    FROM chs_nodes WHERE node = $1::text";
/// Who holds a session's lease, where that node is reached, and whether it is fresh.
const HOLDER: &str = "SELECT l.epoch, l.node, n.address, coalesce(n.expires_at > now(), false)
    FROM chs_leases l LEFT JOIN chs_nodes n ON n.node = l.node WHERE l.session = $1::text";
/// Takes at most $3 leases of nodes expired for more than $2 ms (rows another node is
/// taking at the same moment are skipped, so each goes to one node).
const ADOPT: &str =
    "UPDATE chs_leases l SET epoch = l.epoch + 1, node = $1::text, renewed_at = now()
    WHERE l.session IN (
        SELECT o.session FROM chs_leases o
        WHERE o.node <> $1::text AND o.node <> '' AND NOT EXISTS (
            SELECT 1 FROM chs_nodes n WHERE n.node = o.node
            AND n.expires_at > now() - $2::bigint * interval '1 millisecond')
        LIMIT $3::bigint FOR UPDATE SKIP LOCKED)
    RETURNING l.session, l.epoch";
/// Gives up a lease held at epoch $2: it names no node, so no node redirects to a holder
/// (each answers the session itself, on a request), and no node adopts it unasked.
const RELEASE: &str =
    "UPDATE chs_leases SET node = '' WHERE session = $1::text AND epoch = $2::bigint";
/// Takes a lease if its epoch is still the one read ($3).
const TAKE: &str = "UPDATE chs_leases SET epoch = epoch + 1, node = $1::text, renewed_at = now()
    WHERE session = $2::text AND epoch = $3::bigint RETURNING epoch";

impl Inner {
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
    /// node alive for `ttl_ms` more, if this process is the one that renews it.
    pub(super) async fn renew(&self, ttl_ms: i64) -> Result<Renewal, StoreError> {
        let c = self.conn().await?;
        let address = self.node.advertise.clone().unwrap_or_default();
        let row = c
            .client
            .query_opt(
                RENEW,
                &[&self.node.id, &address, &ttl_ms, &self.incarnation],
            )
            .await
            .map_err(|e| self.failed("renew the leases", e))?;
        Ok(match row.map(|r| r.get::<_, bool>(0)) {
            Some(true) => Renewal::Done(Renewed::Continuously),
            Some(false) => Renewal::Done(Renewed::AfterALapse),
            None => Renewal::Refused(self.renewed_by_another(&c.client).await),
        })
    }

    /// [`Backend::retire`](crate::session::store::Backend::retire).
    pub(super) async fn retire(&self) -> Result<(), StoreError> {
        let c = self.conn().await?;
        c.client
            .execute(RETIRE, &[&self.node.id, &self.incarnation])
            .await
            .map(drop)
            .map_err(|e| self.failed("retire the node", e))
    }

    /// Why a renewal was refused: another process renews this node's row.
    async fn renewed_by_another(&self, client: &Client) -> StoreError {
        let other = client
            .query_opt(RENEWER, &[&self.node.id])
            .await
            .ok()
            .flatten()
            .map(|r| {
                (
                    r.get::<_, String>(0),
                    r.get::<_, String>(1),
                    r.get::<_, i64>(2),
                )
            });
        let (incarnation, address, left_ms) = other.unwrap_or_default();
        StoreError(format!(
            "node id {:?} is in use: another process (incarnation {incarnation}, address \
             {address:?}) renews it, its lease fresh for {left_ms} ms more; give every node \
             its own --node-id",
            self.node.id
        ))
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
            let stored = self.read_one(&client, &k, Fence(epoch)).await?;
            return match stored {
                Some(st) => {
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
            if let Some(st) = self.read_one(&client, &key, Fence(epoch)).await? {
                out.push(st);
            }
        }
        Ok(out)
    }

    /// [`Backend::release`](crate::session::store::Backend::release).
    pub(super) async fn release(&self, key: &str, Fence(epoch): Fence) -> Result<(), StoreError> {
        let c = self.conn().await?;
        c.client
            .execute(RELEASE, &[&key, &epoch])
            .await
            .map(drop)
            .map_err(|e| self.failed("release a lease", e))
    }
}
