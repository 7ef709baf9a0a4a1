//! A fresh database for one test, on either backend: a SQLite file in a temp folder, or a
//! PostgreSQL database created on the server `HRMAP_TEST_POSTGRES_URL` names and dropped when
//! the test ends. [`crate::both_backends!`] turns one test body into a test per backend; the
//! PostgreSQL one is ignored (with the reason) when the crate was built without the variable.
//!
//! Databases left by a killed test process (their names carry its pid) are dropped by the next
//! run.

use std::sync::atomic::{AtomicU64, Ordering};

use sqlx::{Connection, Executor};

/// The variable naming the PostgreSQL server the tests create their databases on.
pub const POSTGRES_URL_VAR: &str = "HRMAP_TEST_POSTGRES_URL";

/// One test's database; a PostgreSQL one is dropped on drop.
pub struct TestDb {
    url: String,
    /// SQLite: the folder holding the file.
    dir: Option<tempfile::TempDir>,
    /// PostgreSQL: the server URL (its maintenance database) and the database's name.
    postgres: Option<(String, String)>,
}

impl TestDb {
    /// A SQLite file `NAME.db` in a fresh temp folder.
    pub fn sqlite(name: &str) -> Self {
        let dir = tempfile::tempdir().expect("temp folder");
        let url = format!(
            "sqlite://{}",
            dir.path().join(format!("{name}.db")).display()
        );
        Self {
            url,
            dir: Some(dir),
            postgres: None,
        }
    }

    /// A fresh PostgreSQL database on the server `HRMAP_TEST_POSTGRES_URL` names (panics when
    /// the variable is missing or the server refuses: the test fails, it is never skipped).
    pub fn postgres(name: &str) -> Self {
        let base = std::env::var(POSTGRES_URL_VAR)
            .unwrap_or_else(|_| panic!("{POSTGRES_URL_VAR} is not set"));
        Self::postgres_on(&base, name)
    }

    /// A fresh database on the PostgreSQL server at `base` (a URL of any of its databases).
    pub fn postgres_on(base: &str, name: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let db = format!(
            "hrmap_t_{}_{}_{}_{}",
            sanitize(name),
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed),
            nanos
        );
        drop_stale(base);
        admin(base, &format!("CREATE DATABASE {db}"));
        Self {
            url: with_database(base, &db),
            dir: None,
            postgres: Some((base.to_owned(), db)),
        }
    }

    /// The URL to give `--db`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The SQLite file's folder (None on PostgreSQL).
    pub fn dir(&self) -> Option<&std::path::Path> {
        self.dir.as_ref().map(|d| d.path())
    }

    /// Whether this is PostgreSQL.
    pub fn is_postgres(&self) -> bool {
        self.postgres.is_some()
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        if let Some((base, db)) = self.postgres.take() {
            admin(&base, &format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)"));
        }
    }
}

/// Drops the test databases left by test processes that are gone (killed before their
/// databases were dropped): their names carry the creating process's pid.
fn drop_stale(base: &str) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| drop_stale_now(base));
}

fn drop_stale_now(base: &str) {
    let names = admin_names(
        base,
        "SELECT datname FROM pg_database WHERE datname LIKE 'hrmap\\_t\\_%'",
    );
    for name in names {
        let parts: Vec<&str> = name.rsplitn(4, '_').collect();
        let Some(pid) = parts.get(2).and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        let alive = std::path::Path::new(&format!("/proc/{pid}")).exists();
        if pid != std::process::id() && !alive {
            admin(
                base,
                &format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"),
            );
        }
    }
}

/// Lower-case letters, digits and `_` only (a database name needs no quoting).
fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .take(24)
        .collect()
}

/// `base` with its database replaced by `db` (the query string kept).
pub fn with_database(base: &str, db: &str) -> String {
    let (head, query) = match base.split_once('?') {
        Some((h, q)) => (h, Some(q)),
        None => (base, None),
    };
    let scheme_end = head.find("://").map_or(0, |i| i + 3);
    let server = match head[scheme_end..].find('/') {
        Some(i) => &head[..scheme_end + i],
        None => head,
    };
    match query {
        Some(q) => format!("{server}/{db}?{q}"),
        None => format!("{server}/{db}"),
    }
}

/// Runs `f` on a fresh connection to `base` from a thread of its own with its own runtime, so
/// it can be called inside or outside a runtime (and from `Drop`).
fn on_admin_connection<T, F>(base: &str, f: F) -> T
where
    T: Send + 'static,
    F: for<'c> FnOnce(
            &'c mut sqlx::PgConnection,
        )
            -> std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send + 'c>>
        + Send
        + 'static,
{
    let base = base.to_owned();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async {
            let mut conn = sqlx::PgConnection::connect(&base)
                .await
                .unwrap_or_else(|e| panic!("connect to {base}: {e}"));
            let out = f(&mut conn).await;
            let _ = conn.close().await;
            out
        })
    })
    .join()
    .expect("database admin thread")
}

/// The first column of a query's rows on `base`.
fn admin_names(base: &str, sql: &str) -> Vec<String> {
    let sql = sql.to_owned();
    on_admin_connection(base, move |conn| {
        Box::pin(async move {
            sqlx::query_scalar(sql.as_str())
                .fetch_all(conn)
                .await
                .unwrap_or_else(|e| panic!("{sql}: {e}"))
        })
    })
}

/// Runs one statement on `base`.
fn admin(base: &str, sql: &str) {
    let sql = sql.to_owned();
    on_admin_connection(base, move |conn| {
        Box::pin(async move {
            conn.execute(sql.as_str())
                .await
                .unwrap_or_else(|e| panic!("{sql}: {e}"));
        })
    })
}

/// `both_backends!(name);` (or `both_backends!(name, flavor = "multi_thread")` for the tokio
/// test's arguments) makes `name::sqlite` and `name::postgres` from `async fn name(db: TestDb)`.
/// Without `HRMAP_TEST_POSTGRES_URL` at build time the PostgreSQL test is ignored.
#[macro_export]
macro_rules! both_backends {
    ($name:ident $(, $($args:tt)*)?) => {
        mod $name {
            #[tokio::test $( ( $($args)* ) )?]
            async fn sqlite() {
                super::$name(super::TestDb::sqlite(stringify!($name))).await
            }

            #[tokio::test $( ( $($args)* ) )?]
            #[cfg_attr(
                not(hrmap_postgres_tests),
                ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
            )]
            async fn postgres() {
                super::$name(super::TestDb::postgres(stringify!($name))).await
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::{admin, admin_names, drop_stale_now, with_database, TestDb, POSTGRES_URL_VAR};

    /// A database named as a test database of a process that is gone is dropped (as the first
    /// test database of a run does); a live process's is kept.
    #[test]
    #[cfg_attr(
        not(hrmap_postgres_tests),
        ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
    )]
    fn databases_of_gone_test_processes_are_dropped() {
        let base = std::env::var(POSTGRES_URL_VAR).unwrap();
        // pid 0 is never a process of ours: stale.
        admin(&base, "DROP DATABASE IF EXISTS hrmap_t_stale_0_0_0");
        admin(&base, "CREATE DATABASE hrmap_t_stale_0_0_0");
        let db = TestDb::postgres("fresh");
        drop_stale_now(&base);
        let names = admin_names(
            &base,
            "SELECT datname FROM pg_database WHERE datname LIKE 'hrmap\\_t\\_%'",
        );
        assert!(!names.is_empty());
        assert!(
            !names.iter().any(|n| n == "hrmap_t_stale_0_0_0"),
            "{names:?}"
        );
        let own = db.url().rsplit('/').next().unwrap().to_owned();
        assert!(names.contains(&own), "{names:?}");
    }

    #[test]
    fn the_database_of_a_url_is_replaced() {
        assert_eq!(
            with_database("postgres://u@127.0.0.1:5432/test", "x"),
            "postgres://u@127.0.0.1:5432/x"
        );
        assert_eq!(
            with_database("postgres://u@h:1/test?sslmode=disable", "x"),
            "postgres://u@h:1/x?sslmode=disable"
        );
        assert_eq!(with_database("postgres://u@h", "x"), "postgres://u@h/x");
    }
}
