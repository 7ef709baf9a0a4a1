//! `hrmap replay` on the real Argoverse 2 sensor log (tests/data) against a real server
//! process, oracle perception: the map the vehicles build is measured against the ground truth.

use hrmap_e2e::{
    hrmap_ok, replay, replay_defaults_ok, replay_ok, test_data, ServerProcess, CORRELATED_NOISE,
};

/// Noisy perception with no perception noise: only the localization error (if any) remains.
const NO_PERCEPTION_NOISE: [&str; 8] = [
    "--perception",
    "noisy",
    "--point-sigma",
    "0",
    "--miss-rate",
    "0",
    "--false-positives",
    "0",
];

#[test]
fn an_oracle_replay_of_the_av2_log_builds_the_map() {
    let log = test_data("av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede");
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("replay.db"), &[]);
    let url = server.url();
    let out = dir.path().join("out");
    let r = replay(
        &url,
        "PIT",
        &out,
        "av2",
        &log,
        &["--perception", "oracle", "--vehicles", "2"],
    );
    let msg = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success() && msg.contains("mIoU"), "{msg}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    // 15.9 s at 10 Hz = 155 frames per vehicle; every upload acknowledged.
    assert_eq!(report["frames"], serde_json::json!(310));
    assert_eq!(report["uploads"], serde_json::json!(310));
    // Upload volume: per vehicle and in total, consistent with each other.
    let per_vehicle = report["per_vehicle"].as_array().unwrap();
    assert_eq!(per_vehicle.len(), 2, "{report}");
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    for v in per_vehicle {
        // 15.9 s of one log: tens to hundreds of metres; 155 uploads of 50 B to 8 KB each.
        let km = f(v, "km_driven");
        assert!((0.02..0.5).contains(&km), "{v}");
        // Both drive the whole log; the second starts part-way, so the one step from the log's
        // end back to its start is not driven, nor the step into its starting pose.
        assert!(
            (f(v, "km_driven") - f(&per_vehicle[0], "km_driven")).abs() < 0.005,
            "{v}"
        );
        let bytes = f(v, "upload_bytes");
        assert!((155.0 * 50.0..155.0 * 8000.0).contains(&bytes), "{v}");
        assert!(
            (f(v, "kb_per_km") - bytes / 1000.0 / km).abs() < 1e-9,
            "{v}"
        );
    }
    let total_bytes: f64 = per_vehicle.iter().map(|v| f(v, "upload_bytes")).sum();
    let total_km: f64 = per_vehicle.iter().map(|v| f(v, "km_driven")).sum();
    assert_eq!(f(&report, "upload_bytes"), total_bytes);
    assert!((f(&report, "km_driven") - total_km).abs() < 1e-12);
    assert!((f(&report, "kb_per_km") - total_bytes / 1000.0 / total_km).abs() < 1e-9);
    assert!(msg.contains("KB/km"), "{msg}");
    let miou = report["miou"].as_f64().unwrap();
    for class in ["divider", "ped_crossing", "boundary"] {
        let iou = report["iou"][class].as_f64().unwrap();
        assert!(iou > 0.7, "{class}: {iou} ({report})");
    }
    assert!(miou > 0.75, "{report}");
    // The map was created with the paper policy.
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "PIT"]);
    assert!(
        info.contains("paper") && info.contains("uploads=310"),
        "{info}"
    );

    // Noisy perception with no noise is the oracle; localization error costs mIoU.
    let one = |map: &str, extra: &[&str]| -> f64 {
        replay_ok(&url, map, &dir.path().join(map), "av2", &log, extra)["miou"]
            .as_f64()
            .unwrap()
    };
    let oracle = one("o", &["--perception", "oracle"]);
    let zero = one("z", &NO_PERCEPTION_NOISE);
    assert_eq!(oracle, zero);
    // The correlated model with no noise is the oracle too; a per-pass localization bias
    // costs mIoU.
    let correlated = [&NO_PERCEPTION_NOISE[..], &["--noise-model", "correlated"]].concat();
    assert_eq!(one("cz", &correlated), oracle);
    let biased = one(
        "cb",
        &[
            &correlated[..],
            &["--loc-bias-m", "0.3", "--loc-bias-rad", "0.01"],
        ]
        .concat(),
    );
    assert!(biased < oracle - 0.03, "oracle {oracle}, biased {biased}");
    let lost = one(
        "l",
        &[
            &NO_PERCEPTION_NOISE[..],
            &["--sigma-t", "0.2", "--sigma-r", "0.02"],
        ]
        .concat(),
    );
    assert!(
        lost < oracle - 0.1,
        "oracle {oracle}, with localization error {lost}"
    );

    // Failed runs below write nothing: their output folder stays absent.
    let nowhere = dir.path().join("nowhere");
    let fails_with = |dataset: &str, root: &str, args: &[&str], expect: &str| {
        let r = replay(&url, "x", &nowhere, dataset, root, args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            !r.status.success() && stderr.contains(expect),
            "{args:?}: {stderr}"
        );
    };
    fails_with(
        "av2",
        &log,
        &["--perception", "noisy", "--miss-rate", "2"],
        "miss rate",
    );
    fails_with(
        "av2",
        &log,
        &["--perception", "noisy", "--loc-bias-m", "0.3"],
        "correlated noise model",
    );
    fails_with(
        "av2",
        &log,
        &["--perception", "noisy", "--noise-model", "sometimes"],
        "independent or correlated",
    );
    // Bad input: an unknown dataset, a folder that is not a log.
    fails_with("kitti", ".", &[], "--dataset kitti");
    fails_with(
        "av2",
        dir.path().to_str().unwrap(),
        &[],
        "neither an Argoverse 2 sensor log",
    );
    assert!(!nowhere.exists(), "a failed replay wrote its output");
}

/// Without a policy or strategy flag, a replay uses the recommended configuration: it creates
/// an `evidence` map (listed by that name) and its vehicles send compact uploads fused by vote,
/// a small part of every frame's bytes.
#[test]
fn a_replay_without_strategy_flags_uses_evidence_and_compact_votes() {
    let log = test_data("av2/sensor/7fab2350-7eaf-3b7e-a39d-6937a4c1bede");
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("defaults.db"), &[]);
    let url = server.url();
    let r = replay_defaults_ok(
        &url,
        "PIT",
        &dir.path().join("out"),
        "av2",
        &log,
        &["--ap-every", "0"],
    );
    assert_eq!(r["upload_strategy"], "compact", "{r}");
    let kb_per_km = r["kb_per_km"].as_f64().unwrap();
    // Every frame costs 1,260-1,330 KB/km on this log; compact votes tens.
    assert!(kb_per_km > 0.0 && kb_per_km < 100.0, "{r}");
    assert!(r["miou"].as_f64().unwrap() > 0.5, "{r}");
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "PIT"]);
    assert!(info.contains("\tevidence (initial=128"), "{info}");
}

/// Each replay of `cases` (arguments, a phrase its error has) fails with it and writes nothing.
fn assert_refused(url: &str, root: &str, dir: &std::path::Path, cases: &[(&[&str], &str)]) {
    assert!(!cases.is_empty());
    let nowhere = dir.join("nowhere");
    for (args, expect) in cases {
        let r = replay(url, "x", &nowhere, "av2", root, args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            !r.status.success() && stderr.contains(expect),
            "{args:?}: {stderr}"
        );
    }
    assert!(!nowhere.exists());
}

/// The forecasting scenario (6 moving vehicles) in tests/data.
const FORECASTING: &str = "av2/forecasting/0a1e6f0a-1817-4a98-b02e-db8c9327d151";

/// The compact strategy on the forecasting scenario's six vehicles: the same map quality as
/// every frame uploaded (oracle and noisy) for a small part of the bytes, votes on the evidence
/// policy a better map for a fortieth of them; bad options refused.
#[test]
fn compact_uploads_build_the_same_map_for_fewer_bytes() {
    let scenario = test_data(FORECASTING);
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("compact.db"), &[]);
    let url = server.url();
    let run = |map: &str, perception: &str, strategy: &[&str]| -> serde_json::Value {
        let args = [
            &[
                "--perception",
                perception,
                "--vehicles",
                "6",
                "--ap-every",
                "0",
            ][..],
            strategy,
        ]
        .concat();
        replay_ok(&url, map, &dir.path().join(map), "av2", &scenario, &args)
    };
    for perception in ["oracle", "noisy"] {
        let every = run(&format!("e{perception}"), perception, &[]);
        let compact = run(
            &format!("c{perception}"),
            perception,
            &["--upload-strategy", "compact", "--compact-fusion", "exact"],
        );
        assert_eq!(every["upload_strategy"], "every-frame");
        assert_eq!(compact["upload_strategy"], "compact");
        let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
        let (m_every, m_compact) = (f(&every, "miou"), f(&compact, "miou"));
        // The six vehicles' uploads commit in an order that changes from run to run and the
        // paper rule depends on the order: with noisy perception repeated runs of the same
        // replay differ by about 0.01 (docs/results.md "Upload volume"), so that case gets 0.015.
        let tolerance = if perception == "oracle" { 0.01 } else { 0.015 };
        assert!(
            (m_every - m_compact).abs() <= tolerance && m_every > 0.5,
            "{perception}: every frame {m_every}, compact {m_compact}"
        );
        // One upload per vehicle (each drives less than the 200 m between uploads).
        assert_eq!(f(&compact, "uploads"), 6.0, "{compact}");
        assert_eq!(f(&every, "km_driven"), f(&compact, "km_driven"));
        let (b_every, b_compact) = (f(&every, "upload_bytes"), f(&compact, "upload_bytes"));
        assert!(
            b_compact > 0.0 && b_compact * 2.5 < b_every,
            "{perception}: every frame {b_every} B, compact {b_compact} B"
        );
        // Votes on the evidence policy: a better map for a twenty-fifth of every frame's bytes
        // (format 3, which costs the server what an update lists, measured 32 KB/km against
        // 977 with oracle perception; format 2 gave 17.8 and 18.8 KB/km against 963 and 1,012:
        // docs/results.md "Compact uploads: server cost per vehicle-km").
        let vote = run(
            &format!("v{perception}"),
            perception,
            &[
                "--upload-strategy",
                "compact",
                "--compact-fusion",
                "vote",
                "--policy",
                "evidence",
            ],
        );
        let (m_vote, kb_vote) = (f(&vote, "miou"), f(&vote, "kb_per_km"));
        assert!(
            m_vote > m_every && kb_vote > 0.0 && kb_vote * 25.0 < f(&every, "kb_per_km"),
            "{perception}: vote {kb_vote} KB/km at {m_vote}, every frame {every}"
        );
    }
    assert_refused(
        &url,
        &scenario,
        dir.path(),
        &[
            (
                &["--upload-strategy", "sometimes"][..],
                "compact, every-frame or none",
            ),
            (
                &["--upload-strategy", "compact", "--compact-every-m", "0"][..],
                "every_m",
            ),
            (
                &["--compact-keep-agreeing"][..],
                "go with --upload-strategy compact",
            ),
            (
                &["--compact-fusion", "vote"][..],
                "go with --upload-strategy compact",
            ),
            (
                &[
                    "--upload-strategy",
                    "compact",
                    "--compact-fusion",
                    "sometimes",
                ][..],
                "exact or vote",
            ),
            (
                &["--compact-settle", "2"][..],
                "go with --upload-strategy compact",
            ),
            (
                &[
                    "--upload-strategy",
                    "compact",
                    "--compact-fusion",
                    "exact",
                    "--compact-settle",
                    "2",
                ][..],
                "goes with --compact-fusion vote",
            ),
            (
                &[
                    "--upload-strategy",
                    "compact",
                    "--compact-fusion",
                    "vote",
                    "--compact-settle",
                    "300",
                ][..],
                "300",
            ),
        ],
    );
}

/// A stale-map replay: a divider shifted by a lane width after the first pass of two vehicles
/// over the forecasting scenario; the map is measured after every pass against the world the
/// vehicles saw, the changed area's IoU drops with the change, and bad plans are refused.
#[test]
fn a_changed_world_is_measured_pass_by_pass() {
    let scenario = test_data(FORECASTING);
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("stale.db"), &[]);
    let url = server.url();
    let common = [
        "--perception",
        "oracle",
        "--vehicles",
        "2",
        "--ap-every",
        "0",
        "--passes",
        "3",
    ];
    let change = ["--change", "shift:divider:3.5", "--change-after-pass", "1"];
    let changed_ious = |r: &serde_json::Value| -> Vec<f64> {
        let passes = r["passes"].as_array().unwrap();
        assert_eq!(passes.len(), 3, "{r}");
        let worlds: Vec<&str> = passes
            .iter()
            .map(|p| p["world"].as_str().unwrap())
            .collect();
        assert_eq!(worlds, ["original", "changed", "changed"]);
        let changed: Vec<f64> = passes
            .iter()
            .map(|p| p["changed_iou"].as_f64().unwrap())
            .collect();
        // recovery_passes is the first pass after the change back within 0.02.
        let first_ok = changed[1..]
            .iter()
            .position(|&c| c >= changed[0] - 0.02)
            .map(|p| p as u64 + 1);
        assert_eq!(r["recovery_passes"].as_u64(), first_ok, "{r}");
        // Traversals of the changed road: none counted before the change, then the same
        // number of vehicles (of the two) every pass, summed; recovery in traversals is the
        // count at the recovery pass.
        assert!(passes[0]["changed_traversals"].is_null(), "{r}");
        let per_pass = passes[1]["changed_traversals"].as_u64().unwrap();
        assert!((1..=2).contains(&per_pass), "{r}");
        assert_eq!(passes[2]["changed_traversals"].as_u64(), Some(2 * per_pass));
        assert_eq!(
            r["recovery_traversals"].as_u64(),
            first_ok.map(|n| n * per_pass),
            "{r}"
        );
        changed
    };
    // The paper rule: the old divider fades by 1 a miss, so a pass after the change the map
    // still shows it.
    let paper = replay_ok(
        &url,
        "paper",
        &dir.path().join("paper"),
        "av2",
        &scenario,
        &[&common[..], &change[..]].concat(),
    );
    let c = changed_ious(&paper);
    assert!(c[0] > 0.6 && c[1] < c[0] - 0.05, "{c:?}");
    // Symmetric updates: it fades within the pass.
    let symmetric = [
        &common[..],
        &change[..],
        &["--s-minus", "30", "--s-th", "90"],
    ]
    .concat();
    let fast = replay_ok(
        &url,
        "fast",
        &dir.path().join("fast"),
        "av2",
        &scenario,
        &symmetric,
    );
    let c = changed_ious(&fast);
    assert!(c[0] > 0.6, "{c:?}");
    assert_eq!(fast["recovery_passes"], 1, "{fast}");
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "fast"]);
    assert!(
        info.contains("s_minus=30") && info.contains("s_th=90"),
        "{info}"
    );
    // Without a change: a measurement per pass and no recovery.
    let plain = replay_ok(
        &url,
        "plain",
        &dir.path().join("plain"),
        "av2",
        &scenario,
        &common,
    );
    assert_eq!(plain["passes"].as_array().unwrap().len(), 3);
    assert!(plain["recovery_passes"].is_null() && plain["passes"][0]["changed_iou"].is_null());
    assert!(plain["recovery_traversals"].is_null());
    assert!(plain["passes"][2]["changed_traversals"].is_null());

    assert_refused(
        &url,
        &scenario,
        dir.path(),
        &[
            (&["--change", "remove:divider"][..], "need --passes"),
            (
                &[
                    "--passes",
                    "2",
                    "--change",
                    "remove:divider",
                    "--change-after-pass",
                    "2",
                ][..],
                "must be in 1..2",
            ),
            (
                &["--passes", "2", "--change-after-pass", "1"][..],
                "go together",
            ),
            (
                &[
                    "--passes",
                    "2",
                    "--change",
                    "move:divider",
                    "--change-after-pass",
                    "1",
                ][..],
                "unknown change",
            ),
            (
                &["--passes", "2", "--traversals", "2"][..],
                "replaces --traversals",
            ),
            (&["--passes", "0"][..], "at least 1"),
        ],
    );
}

/// The `fresh` policy on the forecasting fleet (oracle perception, compact uploads fused by
/// vote): after a divider moves, 90% of the changed pixels are right again within 3
/// traversals of each (report.json `pixel_recovery`), and one adversarial vehicle repeating a
/// fabricated divider 20 times beside the fleet gets none of it made a prior where honest
/// vehicles traversed the road 3 times (away from real dividers), while an `evidence` map
/// takes most of it.
#[test]
fn the_fresh_policy_recovers_within_three_traversals_and_resists_one_adversary() {
    let scenario = test_data(FORECASTING);
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("fresh.db"), &[]);
    let url = server.url();
    let fleet = [
        "--perception",
        "oracle",
        "--vehicles",
        "6",
        "--ap-every",
        "0",
        "--upload-strategy",
        "compact",
        "--compact-fusion",
        "vote",
    ];
    let moved = replay_ok(
        &url,
        "moved",
        &dir.path().join("moved"),
        "av2",
        &scenario,
        &[
            &fleet[..],
            &["--policy", "fresh", "--passes", "5"],
            &["--change", "shift:divider:3.5", "--change-after-pass", "2"],
        ]
        .concat(),
    );
    let pr = &moved["pixel_recovery"];
    assert!(pr["pixels"].as_u64().unwrap() > 1000, "{pr}");
    assert!(pr["traversals_p90"].as_u64().unwrap() <= 3, "{pr}");
    assert!(pr["within_3_traversals"].as_f64().unwrap() >= 0.9, "{pr}");
    assert!(pr["right_at_end"].as_f64().unwrap() >= 0.95, "{pr}");
    // The share of the fabricated divider's clear pixels (0.6 m from any real divider) that
    // honest vehicles have traversed 3 times which the map holds as a prior, after pass 2.
    let attacked = |policy: &str| -> f64 {
        let r = replay_ok(
            &url,
            &format!("attacked-{policy}"),
            &dir.path().join(policy),
            "av2",
            &scenario,
            &[
                &fleet[..],
                &["--policy", policy, "--passes", "2"],
                &["--adversary", "fabricate,repeat=20"],
            ]
            .concat(),
        );
        let passes = r["passes"].as_array().unwrap();
        assert_eq!(passes.len(), 2, "{r}");
        let a = &passes[1]["attack"];
        assert!(a["adversary_drove"].as_bool().unwrap(), "{a}");
        assert!(a["attacked"].as_u64().unwrap() > 50, "{a}");
        assert!(a["attacked_3_honest"].as_u64().unwrap() > 50, "{a}");
        a["adversary_share_3_honest"].as_f64().unwrap()
    };
    let fresh = attacked("fresh");
    assert_eq!(fresh, 0.0);
    let evidence = attacked("evidence");
    assert!(evidence > 0.5, "{evidence}");
    assert_refused(
        &url,
        &scenario,
        dir.path(),
        &[
            (&["--adversary", "fabricate"][..], "need --passes"),
            (&["--passes", "2", "--adversary", "lie"][..], "unknown kind"),
            (
                &["--passes", "2", "--adversary", "fabricate,repeat=0"][..],
                "repeat is 1 to 1000",
            ),
            (
                &["--passes", "2", "--adversary", "erase,from-pass=3"][..],
                "after the last of 2 passes",
            ),
        ],
    );
}

/// Crowd gain under correlated errors (misses for a whole pass, lasting false positives, a
/// per-pass localization bias): with the evidence policy and compact uploads fused by vote the
/// map improves from pass 1 to pass 4; under the paper rule with every frame uploaded it does
/// not, and stays below.
#[test]
fn the_evidence_policy_gains_from_every_pass_under_correlated_errors() {
    let scenario = test_data(FORECASTING);
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(&dir.path().join("crowd.db"), &[]);
    let url = server.url();
    let noisy = [
        &CORRELATED_NOISE[..],
        &["--vehicles", "6", "--ap-every", "0", "--passes", "4"],
    ]
    .concat();
    let mious = |map: &str, extra: &[&str]| -> Vec<f64> {
        let r = replay_ok(
            &url,
            map,
            &dir.path().join(map),
            "av2",
            &scenario,
            &[&noisy[..], extra].concat(),
        );
        r["passes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["miou"].as_f64().unwrap())
            .collect()
    };
    let evidence = mious(
        "evidence",
        &[
            "--policy",
            "evidence",
            "--upload-strategy",
            "compact",
            "--compact-fusion",
            "vote",
        ],
    );
    let paper = mious("paper", &[]);
    assert_eq!((evidence.len(), paper.len()), (4, 4));
    assert!(evidence[3] > evidence[0] + 0.01, "evidence {evidence:?}");
    assert!(paper[3] <= paper[0] + 0.01, "paper {paper:?}");
    assert!(
        evidence[3] > paper[3] + 0.1,
        "evidence {evidence:?}, paper {paper:?}"
    );
    let info = hrmap_ok(&["map", "get", "--server", &url, "--name", "evidence"]);
    assert!(
        info.contains("initial=128") && info.contains("s_plus=17"),
        "{info}"
    );
}
