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
