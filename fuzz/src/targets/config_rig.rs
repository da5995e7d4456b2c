//! Network configs and rigs as a user writes them. The first byte chooses the case: a TOML
//! config, a JSON config, a rig alone, or a rig checked against the `micro` config; the rest
//! is the text. An accepted config is built into its graph (with the structural limits) and,
//! under the budget, its BEV-pool tables for its default rig; an accepted rig is validated.

use quadbev_host::float::exec::pool_tables;
use quadbev_host::graph::NetConfig;
use quadbev_host::limits::frustum_points_bound;
use quadbev_host::rig::Rig;

use super::Outcome;

/// Most frustum points whose pool tables a case builds (the `tiny` preset has 4,608).
pub const MAX_POOL_POINTS: u64 = 20_000;

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    let Some((&which, text)) = data.split_first() else {
        return Outcome::Rejected;
    };
    let Ok(text) = std::str::from_utf8(text) else {
        return Outcome::Rejected;
    };
    match which % 4 {
        0 => config(toml::from_str::<serde_json::Value>(text).ok()),
        1 => config(serde_json::from_str::<serde_json::Value>(text).ok()),
        2 => match Rig::from_json(text) {
            Ok(r) => {
                assert!(
                    r.validate().is_ok(),
                    "Rig::from_json returned an invalid rig"
                );
                Outcome::Accepted
            }
            Err(_) => Outcome::Rejected,
        },
        _ => match Rig::from_json(text) {
            Ok(r) => match r.check_for(&crate::seeds::micro_config()) {
                Ok(()) => Outcome::Accepted,
                Err(_) => Outcome::Rejected,
            },
            Err(_) => Outcome::Rejected,
        },
    }
}

fn config(value: Option<serde_json::Value>) -> Outcome {
    let Some(value) = value else {
        return Outcome::Rejected;
    };
    let Ok(cfg) = NetConfig::from_overrides(value, None) else {
        return Outcome::Rejected;
    };
    let Ok(graph) = quadbev_host::graph::build(&cfg) else {
        return Outcome::Rejected;
    };
    let points = frustum_points_bound(&cfg).unwrap_or(u64::MAX);
    let _ = graph.macs_total(points);
    if points > MAX_POOL_POINTS {
        return Outcome::OverBudget;
    }
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    if rig.check_for(&cfg).is_err() {
        // The default rig has six cameras; a config with other counts needs its own rig.
        return Outcome::Accepted;
    }
    match pool_tables(&cfg, &rig) {
        Ok(_) => Outcome::Accepted,
        Err(_) => Outcome::Rejected,
    }
}
