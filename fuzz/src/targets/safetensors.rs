//! Safetensors weights against the graph of the `micro` network of the seed corpus
//! ([`crate::seeds::micro_config`]).

use std::sync::OnceLock;

use quadbev_host::graph::Graph;
use quadbev_host::weights::Weights;

use super::Outcome;

fn graph() -> &'static Graph {
    static G: OnceLock<Graph> = OnceLock::new();
    G.get_or_init(|| {
        quadbev_host::graph::build(&crate::seeds::micro_config()).expect("the micro network builds")
    })
}

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    match Weights::from_safetensors_bytes(data, graph()) {
        Ok(w) => {
            assert!(
                w.check(graph()).is_ok(),
                "loaded weights fail their own check"
            );
            Outcome::Accepted
        }
        Err(_) => Outcome::Rejected,
    }
}
