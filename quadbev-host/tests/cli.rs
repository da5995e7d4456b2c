//! The `quadbev` binary: JSON info, errors exit non-zero with a message, export writes whole
//! files only.

mod common;
use common::quadbev;

#[test]
fn info_json_is_only_json_with_totals_and_stages() {
    let out = quadbev(&["info", "--preset", "tiny", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON value");
    let stages = v["stages"].as_array().unwrap();
    let sum: u64 = stages.iter().map(|s| s["macs"].as_u64().unwrap()).sum();
    assert_eq!(sum, v["macs_total"].as_u64().unwrap());
    assert!(v["params_total"].as_u64().unwrap() > 0);
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "backbone",
            "neck",
            "depth",
            "view",
            "temporal",
            "bev_encoder",
            "bev_neck",
            "det",
            "map",
            "lane",
            "occ"
        ]
    );
    assert_eq!(
        stages[3]["output_shape"],
        serde_json::json!([1, 16, 32, 32])
    );
    let bp = &v["bev_pool"];
    assert!(bp["kept_points"].as_u64().unwrap() > 0 && bp["table_bytes"].as_u64().unwrap() > 0);
    // The resolved config, for a trainer to read sizes from instead of typing them again.
    let c = &v["config"];
    assert_eq!(c["name"], "tiny");
    assert_eq!(c["context_channels"], 16);
    let cfg = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tools/torch/configs/other.toml"
    );
    let o = quadbev(&["info", "--config", cfg, "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_ne!(o["config"], v["config"]);
    assert_eq!(o["config"]["name"], o["name"]);
}

/// `dataset` writes the splits' scenes and dataset.json, or nothing at all.
#[test]
fn dataset_writes_every_split_or_nothing() {
    let dir = common::temp_dir("cli", "dataset");
    let out = dir.join("ds");
    let os = out.to_str().unwrap();
    let r = quadbev(&[
        "dataset", "--train", "2", "--val", "1", "--test", "1", "--frames", "2", "--out", os,
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("scene 4/4"),
        "progress"
    );
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(meta["splits"]["train"]["first_seed"], 100_000);
    assert_eq!(meta["splits"]["test"]["scenes"], 1);
    assert_eq!(meta["network"]["name"], "tiny");
    assert_eq!(meta["rig"]["cameras"].as_array().unwrap().len(), 6);
    for sd in ["train/100000", "train/100001", "val/20000", "test/30000"] {
        let names = common::names(&out.join(sd));
        assert_eq!(
            names,
            [
                "depth.npy",
                "frames.json",
                "images.npy",
                "map.npy",
                "occ.npy"
            ],
            "{sd}"
        );
    }
    let bad = dir.join("bad");
    let r = quadbev(&["dataset", "--val", "20000", "--out", bad.to_str().unwrap()]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("split holds"));
    assert!(!bad.exists(), "nothing written");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn paper_info_reports_the_papers_size() {
    let out = quadbev(&["info", "--preset", "paper", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let gmac = v["macs_total"].as_u64().unwrap() as f64 / 1e9;
    assert!((250.0..=280.0).contains(&gmac), "{gmac}");
}

#[test]
fn config_file_overrides_the_preset() {
    let dir = std::env::temp_dir().join(format!("qb-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("c.toml");
    std::fs::write(&cfg, "context_channels = 8\n[bev]\ncell = 6.4\n").unwrap();
    let out = quadbev(&[
        "info",
        "--preset",
        "tiny",
        "--config",
        cfg.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        v["stages"][3]["output_shape"],
        serde_json::json!([1, 8, 16, 16])
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn errors_exit_nonzero_with_a_message_and_leave_no_file() {
    let out = quadbev(&["info", "--preset", "huge"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown preset `huge`"));

    let dir = std::env::temp_dir().join(format!("qb-cli-err-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("no-such.safetensors");
    let target = dir.join("m.onnx");
    let out = quadbev(&[
        "export-onnx",
        "--preset",
        "tiny",
        "--weights",
        missing.to_str().unwrap(),
        "--out",
        target.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such.safetensors"));
    assert!(
        std::fs::read_dir(&dir).unwrap().next().is_none(),
        "nothing written"
    );

    let out = quadbev(&[
        "export-onnx",
        "--preset",
        "tiny",
        "--out",
        target.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let bytes = std::fs::read(&target).unwrap();
    assert!(bytes.len() > 4 * 500_000, "weights are in the model");
    std::fs::remove_dir_all(&dir).ok();
}
