//! The trained weights committed with the project (`train/weights/`, each with its model card
//! `MODEL_CARD.md`), built into the library so that every command finds them without a path,
//! and [`WeightSource`]: where a network's float weights come from.
//!
//! Trained weights belong to the exact config they were trained as: [`for_config`] gives them
//! only for a config equal to their preset's, `tiny` or `small` ([`ALL`]; a `--config` file of
//! other sizes, or the `paper` preset, has none and defaults to synthetic weights). Their
//! [`TrainedWeights::id`] (preset and FNV-1a 64 digest of the file) goes into a blob's Meta, so
//! that `validate` and `eval` of the blob rebuild its float network from the same weights, or
//! refuse when this build holds other ones.

use std::path::{Path, PathBuf};

use crate::graph::{Graph, NetConfig};
use crate::weights::Weights;
use crate::{Error, Result};

/// One preset's trained weights.
#[derive(Debug)]
pub struct TrainedWeights {
    /// The preset they were trained as.
    pub preset: &'static str,
    /// Their file in the repository.
    pub file: &'static str,
    /// The safetensors bytes.
    pub bytes: &'static [u8],
}

/// The `tiny` preset's weights (`train/weights/MODEL_CARD.md` says how they were made).
pub static TINY: TrainedWeights = TrainedWeights {
    preset: "tiny",
    file: "train/weights/tiny.safetensors",
    bytes: include_bytes!("../../train/weights/tiny.safetensors"),
};

/// The `small` preset's weights (`train/weights/MODEL_CARD.md`, section `small`).
pub static SMALL: TrainedWeights = TrainedWeights {
    preset: "small",
    file: "train/weights/small.safetensors",
    bytes: include_bytes!("../../train/weights/small.safetensors"),
};

/// Every preset's trained weights.
pub static ALL: [&TrainedWeights; 2] = [&TINY, &SMALL];

impl TrainedWeights {
    /// `"{preset} fnv1a64:{digest of the file}"`: names these weights in a blob's Meta.
    pub fn id(&self) -> String {
        format!(
            "{} fnv1a64:{:016x}",
            self.preset,
            quadbev_core::digest::fnv1a64(self.bytes)
        )
    }

    /// The weights, checked against `graph`.
    pub fn load(&self, graph: &Graph) -> Result<Weights> {
        Weights::from_safetensors_bytes(self.bytes, graph)
            .map_err(|e| Error::invalid(format!("trained weights {}: {e}", self.file)))
    }
}

/// The trained weights of `config`: only for a config equal to a preset that has them.
pub fn for_config(config: &NetConfig) -> Option<&'static TrainedWeights> {
    ALL.iter()
        .copied()
        .find(|t| NetConfig::preset(t.preset).is_ok_and(|p| p == *config))
}

/// Where a network's float weights come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WeightSource {
    /// The config's trained weights ([`for_config`]); an error for a config without them.
    Trained,
    /// Synthetic weights from a seed ([`Weights::synthetic`]).
    Synthetic(u64),
    /// A safetensors file.
    File(PathBuf),
}

impl WeightSource {
    /// The default for `config`: its trained weights where it has them, else synthetic seed 0.
    pub fn default_for(config: &NetConfig) -> Self {
        match for_config(config) {
            Some(_) => Self::Trained,
            None => Self::Synthetic(0),
        }
    }

    /// The source a command line names: `trained`, `synthetic` (with `seed`, default 0) or a
    /// file path; no name: `seed` alone means synthetic, nothing means [`Self::default_for`].
    /// A seed with trained weights or a file is refused.
    pub fn from_args(name: Option<&str>, seed: Option<u64>, config: &NetConfig) -> Result<Self> {
        let source = match name {
            None => match seed {
                Some(s) => Self::Synthetic(s),
                None => Self::default_for(config),
            },
            Some(n) => match Self::file_arg(n) {
                Some(path) => Self::File(path.to_path_buf()),
                None if n == "trained" => Self::Trained,
                None => Self::Synthetic(seed.unwrap_or(0)),
            },
        };
        if seed.is_some() && !matches!(source, Self::Synthetic(_)) {
            return Err(Error::invalid(
                "--seed applies to synthetic weights only (--weights synthetic)",
            ));
        }
        Ok(source)
    }

    /// The file a command line's weights name `name` is: `None` for the keywords `trained`
    /// and `synthetic` ([`Self::from_args`]).
    pub fn file_arg(name: &str) -> Option<&Path> {
        match name {
            "trained" | "synthetic" => None,
            path => Some(Path::new(path)),
        }
    }

    /// The weights file, if the source is one.
    pub fn file(&self) -> Option<&Path> {
        match self {
            Self::File(p) => Some(p),
            _ => None,
        }
    }

    /// The seed, if the weights are synthetic.
    pub fn seed(&self) -> Option<u64> {
        match self {
            Self::Synthetic(s) => Some(*s),
            _ => None,
        }
    }

    /// The trained weights `graph`'s config would use, or an error saying it has none.
    fn trained(graph: &Graph) -> Result<&'static TrainedWeights> {
        for_config(&graph.config).ok_or_else(|| {
            Error::invalid(format!(
                "the `{}` network has no trained weights (only the built-in presets {} have): \
                 use --weights synthetic or a weights file",
                graph.config.name,
                ALL.map(|t| format!("`{}`", t.preset)).join(" and ")
            ))
        })
    }

    /// The id of the trained weights this source loads for `graph` (`None` unless trained).
    pub fn trained_id(&self, graph: &Graph) -> Result<Option<String>> {
        match self {
            Self::Trained => Ok(Some(Self::trained(graph)?.id())),
            _ => Ok(None),
        }
    }

    /// Loads the weights for `graph`.
    pub fn load(&self, graph: &Graph) -> Result<Weights> {
        match self {
            Self::Trained => Self::trained(graph)?.load(graph),
            Self::Synthetic(seed) => Ok(Weights::synthetic(graph, *seed)),
            Self::File(p) => Weights::load_safetensors(p, graph),
        }
    }

    /// A one-line description for reports and the blob's Meta (`trained tiny (file)`,
    /// `synthetic seed N`, or the file's name).
    pub fn describe(&self, graph: &Graph) -> String {
        match self {
            Self::Trained => match for_config(&graph.config) {
                Some(t) => format!("trained {} ({})", t.preset, t.file),
                None => "trained (none for this network)".into(),
            },
            Self::Synthetic(seed) => format!("synthetic seed {seed}"),
            Self::File(p) => p
                .file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_tiny_and_small_presets_have_trained_weights() {
        let tiny = NetConfig::tiny();
        assert_eq!(for_config(&tiny).map(|t| t.preset), Some("tiny"));
        assert_eq!(
            for_config(&NetConfig::small()).map(|t| t.preset),
            Some("small")
        );
        assert!(for_config(&NetConfig::paper()).is_none());
        let mut other = NetConfig::tiny();
        other.context_channels += 1;
        assert!(for_config(&other).is_none(), "same name, other sizes");
        assert_eq!(WeightSource::default_for(&tiny), WeightSource::Trained);
        assert_eq!(
            WeightSource::default_for(&NetConfig::paper()),
            WeightSource::Synthetic(0)
        );
    }

    #[test]
    fn the_trained_weights_load_into_their_graphs() {
        for t in ALL {
            let g = crate::graph::build(&NetConfig::preset(t.preset).unwrap()).unwrap();
            let w = WeightSource::Trained.load(&g).unwrap();
            assert_ne!(w, Weights::synthetic(&g, 0));
            let id = WeightSource::Trained.trained_id(&g).unwrap().unwrap();
            let prefix = format!("{} fnv1a64:", t.preset);
            assert!(
                id.starts_with(&prefix) && id.len() == prefix.len() + 16,
                "{id}"
            );
        }
        let paper = crate::graph::build(&NetConfig::paper()).unwrap();
        let e = WeightSource::Trained.load(&paper).unwrap_err().to_string();
        assert!(e.contains("no trained weights"), "{e}");
    }

    #[test]
    fn command_line_sources() {
        let c = NetConfig::tiny();
        let p = NetConfig::paper();
        let src = |n, s, c: &NetConfig| WeightSource::from_args(n, s, c);
        assert_eq!(src(None, None, &c).unwrap(), WeightSource::Trained);
        assert_eq!(src(None, None, &p).unwrap(), WeightSource::Synthetic(0));
        assert_eq!(src(None, Some(3), &c).unwrap(), WeightSource::Synthetic(3));
        assert_eq!(
            src(Some("synthetic"), Some(3), &c).unwrap(),
            WeightSource::Synthetic(3)
        );
        assert_eq!(
            src(Some("w.safetensors"), None, &c).unwrap(),
            WeightSource::File("w.safetensors".into())
        );
        assert!(src(Some("trained"), Some(1), &c).is_err());
        assert!(src(Some("w.safetensors"), Some(1), &c).is_err());
    }
}
