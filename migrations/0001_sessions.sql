-- chs schema 1: durable sessions, as src/session/postgres.rs writes and reads them.
-- Applied once, in order, by `chs serve --store postgres://...` at start (the version is
-- recorded in chs_migrations). Values are the store's encodings as bytes (bytea), so that
-- an entry that does not decode is reported by recovery, never refused or changed here.

-- The store's encoding format (src/session/store.rs FORMAT); a chs reading another refuses.
CREATE TABLE chs_meta (
    key   text PRIMARY KEY,
    value bigint NOT NULL
);
INSERT INTO chs_meta (key, value) VALUES ('format', 2);

-- One row per session: its creation record.
CREATE TABLE chs_sessions (
    id     text PRIMARY KEY,
    record bytea NOT NULL
);

-- Every accepted change, numbered from 0 per session; the entries a snapshot covers are
-- deleted with it.
CREATE TABLE chs_log (
    session text   NOT NULL REFERENCES chs_sessions (id) ON DELETE CASCADE,
    n       bigint NOT NULL,
    entry   bytea  NOT NULL,
    PRIMARY KEY (session, n)
);

-- The latest snapshot of a session: the state after its first `upto` entries.
CREATE TABLE chs_snapshots (
    session text   PRIMARY KEY REFERENCES chs_sessions (id) ON DELETE CASCADE,
    upto    bigint NOT NULL,
    state   bytea  NOT NULL
);
