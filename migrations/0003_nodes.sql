-- chs schema 3: nodes that renew their leases, and where clients reach them
-- (src/session/postgres.rs, src/session/lease.rs).
-- A node holds its sessions' leases (chs_leases.node) for as long as its own row here is
-- fresh: it renews `expires_at` every second or so (one row per node, whatever the number
-- of sessions it holds). A lease whose node row is missing or past `expires_at` (by the
-- database's clock, so nodes' clocks never matter) may be taken over by another node,
-- which raises the lease's epoch: the old holder's commits are then fenced.

CREATE TABLE chs_nodes (
    node       text        PRIMARY KEY,
    -- The URL clients are redirected to for this node's sessions (`--advertise`); empty
    -- when the node advertises none.
    address    text        NOT NULL,
    expires_at timestamptz NOT NULL
);
