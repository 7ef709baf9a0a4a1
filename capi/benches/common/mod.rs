//! What the `hrmap_local_map` benchmarks share: an in-process server holding a 20-frame drive,
//! the Rust reader they compare with, the C client and the caller's buffers.

#![allow(dead_code)] // each benchmark uses its part

use std::ffi::CString;
use std::sync::LazyLock;

use ::hrmap_client::cache::{CacheConfig, TileCache};
use ::hrmap_client::MapConnection;
use hrmap_c::client::{
    hrmap_client, hrmap_client_free, hrmap_connect, hrmap_local_map, write_priors,
    HRMAP_LOCAL_MAP_LEN, HRMAP_PRIOR_CELLS,
};
use hrmap_core::{LocalRaster, Policy, Pose2, Priors, CHANNELS, QUERY_CELLS};

pub const MAP: &str = "bench";

pub fn pose() -> Pose2 {
    Pose2::new(110.0, 40.0, 0.05).unwrap()
}

/// The server's URL: started once, on a thread of its own, with a map holding a short drive.
pub static SERVER: LazyLock<String> = LazyLock::new(|| {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let dir = tempfile::tempdir().unwrap();
            let db = format!("sqlite://{}", dir.path().join("bench.db").display());
            let server = hrmap_server::spawn(hrmap_server::Config::new(db))
                .await
                .unwrap();
            let mut conn = MapConnection::builder(&server.url())
                .connect()
                .await
                .unwrap();
            conn.admin()
                .create_map(MAP, &Policy::paper())
                .await
                .unwrap();
            let mut raster = LocalRaster::zeros();
            for r in 0..200 {
                raster.set(0, r, 44, 1);
                raster.set(2, r, 70, 1);
            }
            for k in 0..20 {
                let pose = Pose2::new(100.0 + f64::from(k), 40.0, 0.0).unwrap();
                let upload = ::hrmap_client::connection::Upload {
                    map: MAP,
                    vehicle_id: "bench",
                    upload_id: &format!("bench-{k}"),
                    timestamp_ns: i64::from(k),
                    pose,
                    raster: &raster,
                };
                conn.upload(&upload, true).await.unwrap();
            }
            tx.send(server.url()).unwrap();
            std::future::pending::<()>().await;
            drop(dir);
        });
    });
    rx.recv().unwrap()
});

pub struct RustReader {
    rt: tokio::runtime::Runtime,
    conn: MapConnection,
    cache: TileCache,
    /// The priors of the last read.
    pub priors: Priors,
}

impl RustReader {
    pub fn new() -> Self {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let mut conn = rt
            .block_on(MapConnection::builder(&SERVER).connect())
            .unwrap();
        let info = rt.block_on(conn.get_map(MAP)).unwrap();
        let mut cache = TileCache::new(CacheConfig::default()).unwrap();
        cache.add_map(MAP, info.policy);
        let mut me = Self {
            rt,
            conn,
            cache,
            priors: Priors::new(QUERY_CELLS).unwrap(),
        };
        me.read();
        assert!(me.priors.query.kept() > 0, "the drive is in the priors");
        me
    }

    pub fn read(&mut self) {
        let pose = pose();
        self.rt
            .block_on(self.cache.refresh(&mut self.conn, MAP, &pose))
            .unwrap();
        self.cache
            .priors_into(MAP, &pose, &mut self.priors)
            .unwrap();
    }
}

/// The caller's buffers of `hrmap_local_map`.
pub struct Buffers {
    local_map: Vec<f32>,
    prior_pos: Vec<i64>,
    prior_label: Vec<f32>,
    prior_mask: Vec<u8>,
}

impl Buffers {
    pub fn new() -> Self {
        Self {
            local_map: vec![0.0; HRMAP_LOCAL_MAP_LEN],
            prior_pos: vec![0; HRMAP_PRIOR_CELLS],
            prior_label: vec![0.0; HRMAP_PRIOR_CELLS * CHANNELS],
            prior_mask: vec![0; HRMAP_PRIOR_CELLS],
        }
    }

    /// The copy the C call makes.
    pub fn fill(&mut self, p: &Priors) {
        write_priors(
            p,
            &mut self.local_map,
            &mut self.prior_pos,
            &mut self.prior_label,
            &mut self.prior_mask,
        );
    }
}

/// A C client of the benchmark's server, and the call it makes.
pub struct CReader {
    client: *mut hrmap_client,
    map: CString,
    /// The caller's buffers.
    pub out: Buffers,
}

impl CReader {
    /// Connects through `hrmap_connect` and makes one call.
    pub fn new() -> Self {
        let url = CString::new(SERVER.as_str()).unwrap();
        let mut client: *mut hrmap_client = std::ptr::null_mut();
        // SAFETY: valid strings and a pointer to write the client to.
        let rc = unsafe {
            hrmap_connect(
                url.as_ptr(),
                std::ptr::null(),
                std::ptr::null(),
                &mut client,
            )
        };
        assert_eq!(rc, 0);
        let mut me = Self {
            client,
            map: CString::new(MAP).unwrap(),
            out: Buffers::new(),
        };
        assert_eq!(me.read(), 0);
        assert!(me.out.prior_mask.contains(&1), "the drive is in the priors");
        me
    }

    /// One `hrmap_local_map` at [`pose`].
    pub fn read(&mut self) -> i32 {
        let p = pose();
        let out = &mut self.out;
        // SAFETY: a live client and buffers of the lengths the call writes.
        unsafe {
            hrmap_local_map(
                self.client,
                self.map.as_ptr(),
                p.x_m,
                p.y_m,
                p.yaw_rad,
                out.local_map.as_mut_ptr(),
                out.prior_pos.as_mut_ptr(),
                out.prior_label.as_mut_ptr(),
                out.prior_mask.as_mut_ptr(),
            )
        }
    }
}

impl Drop for CReader {
    fn drop(&mut self) {
        // SAFETY: made by hrmap_connect, used by no one else.
        unsafe { hrmap_client_free(self.client) };
    }
}
