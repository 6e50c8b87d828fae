-- chs schema 4: which process renews a node's row (src/session/store/postgres/ownership.rs).
-- Each process that opens the store as a node draws a fresh incarnation id. A renewal
-- updates the row only when it names the same incarnation, or when the row has expired
-- (the node's earlier life died): so a second process started with the same --node-id
-- while the first still renews is refused, instead of both taking the node's sessions
-- from each other in turn.

ALTER TABLE chs_nodes ADD COLUMN incarnation text NOT NULL DEFAULT '';
