-- chs schema 2: session ownership by lease, with fencing (src/session/postgres.rs).
-- Each session has one lease row; a node that loads (recovers) a session takes its lease by
-- raising the epoch, and every commit of a node checks, under a row lock, that the epoch it
-- holds is still the lease's: a node whose lease was taken can never commit again.

CREATE TABLE chs_leases (
    session    text        PRIMARY KEY REFERENCES chs_sessions (id) ON DELETE CASCADE,
    epoch      bigint      NOT NULL,
    node       text        NOT NULL,
    renewed_at timestamptz NOT NULL DEFAULT now()
);
INSERT INTO chs_leases (session, epoch, node) SELECT id, 0, 'migration' FROM chs_sessions;
