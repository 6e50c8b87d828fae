//! The PostgreSQL store's tests: a fresh database on the server `CHS_TEST_POSTGRES` names
//! (`bash scripts/pg.sh` starts one and sets it), or a printed skip when it is unset.

/// The environment variable with the server's URL.
pub const VAR: &str = "CHS_TEST_POSTGRES";

/// A new, empty database for one test (`None`, with a message, without a server).
pub fn fresh_database(test: &str) -> Option<String> {
    let Ok(base) = std::env::var(VAR) else {
        eprintln!(
            "SKIP {test}: {VAR} is unset (run it through `bash scripts/pg.sh cargo test ...`)"
        );
        return None;
    };
    let name = format!(
        "chs_{}_{}_{}",
        test.replace(|c: char| !c.is_ascii_alphanumeric(), "_"),
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos()
    );
    exec(&base, &format!("CREATE DATABASE {name}"));
    let (root, _) = base
        .rsplit_once('/')
        .expect("CHS_TEST_POSTGRES is postgres://user@host:port/db");
    Some(format!("{root}/{name}"))
}

/// Runs `f` with a client of the database `url`, on a thread and runtime of its own
/// (callers may be inside a tokio runtime).
fn with_client<T, F, Fut>(url: &str, f: F) -> T
where
    T: Send + 'static,
    F: FnOnce(tokio_postgres::Client) -> Fut + Send + 'static,
    Fut: std::future::Future<Output = T>,
{
    let url = url.to_string();
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(async {
                let (client, conn) = tokio_postgres::connect(&url, tokio_postgres::NoTls)
                    .await
                    .unwrap_or_else(|e| panic!("cannot connect to {url}: {e}"));
                tokio::spawn(conn);
                f(client).await
            })
    })
    .join()
    .unwrap()
}

/// Runs `sql` (statements, no parameters) on the database `url`.
pub fn exec(url: &str, sql: &str) {
    let sql = sql.to_string();
    with_client(url, |client| async move {
        client
            .batch_execute(&sql)
            .await
            .unwrap_or_else(|e| panic!("{sql}: {e:?}"));
    })
}

/// The first column of the rows `sql` returns, as text.
pub fn query(url: &str, sql: &str) -> Vec<String> {
    let sql = sql.to_string();
    with_client(url, |client| async move {
        client
            .simple_query(&sql)
            .await
            .unwrap()
            .into_iter()
            .filter_map(|m| match m {
                tokio_postgres::SimpleQueryMessage::Row(r) => {
                    Some(r.get(0).unwrap_or("").to_string())
                }
                _ => None,
            })
            .collect()
    })
}

/// The cluster tests' check that the store holds what was acknowledged: the seq and step
/// count of session `id` read through `base` are `last` (every acknowledged step stored,
/// none applied twice), and each log entry still in the store holds the answer
/// `acked(seq)` returns for its seq. Returns how many entries were compared.
pub fn check_stored_answers(
    c: &reqwest::blocking::Client,
    base: &str,
    url: &str,
    id: &str,
    last: u64,
    acked: impl Fn(u64) -> serde_json::Value,
) -> usize {
    let state: serde_json::Value = c
        .get(format!("{base}/v1/sessions/{id}"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(
        state["session"]["seq"], last,
        "{id}: the store has every acknowledged step"
    );
    assert_eq!(
        state["session"]["step"], last,
        "{id}: no step applied twice"
    );
    let logged = query(
        url,
        &format!(
            "SELECT convert_from(entry, 'UTF8') FROM chs_log WHERE session = '{id}' ORDER BY n"
        ),
    );
    for e in &logged {
        let e: serde_json::Value = serde_json::from_str(e).unwrap();
        let seq = e["response"]["seq"].as_u64().unwrap();
        assert_eq!(
            e["response"],
            acked(seq),
            "{id}: the stored answer of seq {seq} is the one acknowledged"
        );
    }
    logged.len()
}
