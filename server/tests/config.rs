//! An embedded server (the library's `spawn`/`run`, as a program embedding the service calls
//! them) is held to the binary's rules: a bad configuration is refused before anything is
//! opened, naming the setting, and a second server on the same SQLite file is refused.

use hrmap_server::{Config, ServerError};

fn sqlite(dir: &std::path::Path) -> String {
    format!("sqlite://{}", dir.join("embedded.db").display())
}

#[tokio::test]
async fn an_embedded_server_with_a_bad_configuration_is_refused_naming_the_setting() {
    let dir = tempfile::tempdir().unwrap();
    let db = sqlite(dir.path());
    type Tune = Box<dyn Fn(&mut Config)>;
    let cases: Vec<(Tune, &str)> = vec![
        (
            Box::new(|c| c.handshake_timeout_s = 0.0),
            "--handshake-timeout-s",
        ),
        (
            Box::new(|c| c.idle_timeout_s = f64::NAN),
            "--idle-timeout-s",
        ),
        (
            Box::new(|c| c.request_timeout_s = -1.0),
            "--request-timeout-s",
        ),
        (Box::new(|c| c.drain_timeout_s = -1.0), "--drain-timeout-s"),
        (Box::new(|c| c.max_maps = 0), "--max-maps"),
        (Box::new(|c| c.max_connections = 0), "--max-connections"),
        (
            Box::new(|c| c.checkpoint_uploads = 0),
            "--checkpoint-uploads must be at least 1",
        ),
        (
            Box::new(|c| c.max_streams_per_connection = 0),
            "--max-streams-per-connection",
        ),
        (Box::new(|c| c.node_id = Some("a".into())), "--advertise"),
        (Box::new(|c| c.vehicle_rate = Some(5.0)), "--vehicle-burst"),
        (
            Box::new(|c| {
                c.vehicle_rate = Some(-1.0);
                c.vehicle_burst = Some(2.0);
            }),
            "--vehicle-rate must be positive",
        ),
        (Box::new(|c| c.max_speed_mps = Some(0.0)), "--max-speed-mps"),
        (
            Box::new(|c| c.tls_cert = Some("cert.pem".into())),
            "--tls-key",
        ),
        (
            Box::new(|c| c.client_ca = Some("ca.pem".into())),
            "--client-ca",
        ),
        (
            Box::new(|c| c.auth = Some(hrmap_server::config::AuthArg::Mtls)),
            "--auth mtls needs TLS",
        ),
    ];
    assert!(!cases.is_empty());
    for (tune, expect) in cases {
        let mut config = Config::new(db.clone());
        tune(&mut config);
        let err = hrmap_server::spawn(config).await.err().expect("refused");
        assert!(matches!(err, ServerError::Config(_)), "{err:?}");
        assert!(err.to_string().contains(expect), "{expect}: {err}");
        assert!(
            !dir.path().join("embedded.db").exists(),
            "{expect}: the database was opened"
        );
    }
}

#[tokio::test]
async fn a_second_embedded_server_on_the_same_sqlite_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = sqlite(dir.path());
    let first = hrmap_server::spawn(Config::new(db.clone())).await.unwrap();
    let err = hrmap_server::spawn(Config::new(db.clone()))
        .await
        .err()
        .expect("a second server on the file is refused");
    assert!(matches!(err, ServerError::DatabaseInUse { .. }), "{err:?}");
    assert!(
        err.to_string().contains("in use by another hrmap-server"),
        "{err}"
    );
    // The first serves on; once it stops, the file is free again.
    let mut conn = hrmap_client::MapConnection::builder(&first.url())
        .connect()
        .await
        .unwrap();
    conn.list_maps().await.unwrap();
    first.stop().await.unwrap();
    let again = hrmap_server::spawn(Config::new(db)).await.unwrap();
    again.stop().await.unwrap();
}

#[test]
fn a_new_config_takes_every_declared_default_and_no_variable() {
    let config = Config::new("sqlite://x.db");
    assert_eq!(config.db_url, "sqlite://x.db");
    assert_eq!(config.max_batch, 512);
    assert_eq!(config.max_message_bytes, 1 << 20);
    assert_eq!(config.grpc.to_string(), "127.0.0.1:50051");
    assert_eq!(config.auth, None);
    assert!(!config.compact_upload_log);
}
