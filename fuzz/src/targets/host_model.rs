//! The host's whole check of a blob: [`HostModel::from_bytes`] (the core load, the Meta and
//! Rig JSON sections on their own and against the graph) and the description `quadbev
//! inspect` prints ([`Inspection::of_bytes`], its table and JSON).

use quadbev_host::inspect::Inspection;
use quadbev_host::int8::sim::HostModel;

use super::Outcome;

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    let inspected = match Inspection::of_bytes(data) {
        Ok(i) => {
            let _ = i.table();
            let _ = i.to_json();
            true
        }
        Err(_) => false,
    };
    match HostModel::from_bytes(data) {
        Ok(m) => {
            // The config a valid blob carries is within the validated bounds.
            assert!(
                m.config().validate().is_ok(),
                "HostModel accepted a config that does not validate"
            );
            assert!(inspected, "HostModel accepted a blob that inspect refused");
            Outcome::Accepted
        }
        Err(_) => Outcome::Rejected,
    }
}
