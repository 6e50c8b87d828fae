//! How a PostgreSQL error reads in a [`StoreError`](super::StoreError): the error and its
//! causes on one line. Exists apart because both the store's statements (`mod.rs`) and the
//! migrations (`migrations.rs`) report errors so, and the migrations run below the store.

/// An error and its causes, one line (tokio-postgres puts the server's message in a cause).
pub(super) fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        cur = c.source();
    }
    s
}
