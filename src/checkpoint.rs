//! Checkpoints: one safetensors file holding the online and target networks, the optimizer's
//! moments (all by parameter path) and, as JSON metadata, the configs, counters and RNG state:
//! enough to resume exactly. Files are written atomically. Any safetensors reader (PyTorch's
//! included) can open them; [`export_encoder`] writes the encoder alone under PyTorch's
//! `nn.Sequential` names, and [`import_encoder`] reads such a file back.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rand_pcg::Pcg64;
use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Counters, DqnConfig, optim};
use crate::model::QNetworkConfig;
use crate::model::params::{self, HostTensor, NamedParams};
use crate::{Error, Result};

const FORMAT: u32 = 1;

/// The JSON part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Meta {
    pub format: u32,
    pub net: QNetworkConfig,
    pub dqn: DqnConfig,
    pub counters: Counters,
    pub adam_step: u64,
    pub rng: Pcg64,
    pub frozen_conv_layers: usize,
    pub frozen_head: bool,
    /// Whatever the trainer needs to resume (stage, progress, run seed).
    pub trainer: serde_json::Value,
    /// Elastic weight consolidation: each anchored parameter's constant term (its Fisher and
    /// weighted anchor are the tensors `ewc.fisher.PATH` and `ewc.weighted.PATH`).
    #[serde(default)]
    pub ewc_constants: std::collections::BTreeMap<String, f64>,
}

/// A checkpoint read from disk.
pub struct Checkpoint {
    pub path: PathBuf,
    pub meta: Meta,
    tensors: NamedParams,
}

fn to_bytes(data: &[f32]) -> Vec<u8> {
    data.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn serialize(
    tensors: &[(String, HostTensor)],
    metadata: Option<HashMap<String, String>>,
) -> std::result::Result<Vec<u8>, String> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
        tensors.iter().map(|(n, t)| (n.clone(), t.shape.clone(), to_bytes(&t.data))).collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(n, shape, b)| {
            Ok((
                n.clone(),
                TensorView::new(Dtype::F32, shape.clone(), b).map_err(|e| e.to_string())?,
            ))
        })
        .collect::<std::result::Result<_, String>>()?;
    safetensors::serialize(views, metadata).map_err(|e| e.to_string())
}

/// Saves `agent` to `path` atomically.
pub fn save(agent: &Agent, trainer: serde_json::Value, path: &Path) -> Result<()> {
    let mut tensors: Vec<(String, HostTensor)> = Vec::new();
    for (prefix, net) in [("online", agent.online_params()), ("target", agent.target_params())] {
        tensors.extend(net.into_iter().map(|(k, v)| (format!("{prefix}.{k}"), v)));
    }
    for (path, m) in &agent.optim.moments {
        let shape = vec![m.m.len()];
        tensors.push((
            format!("adam.m.{path}"),
            HostTensor { shape: shape.clone(), data: m.m.clone() },
        ));
        tensors.push((
            format!("adam.v.{path}"),
            HostTensor { shape: shape.clone(), data: m.v.clone() },
        ));
        if !m.v_max.is_empty() {
            tensors
                .push((format!("adam.v_max.{path}"), HostTensor { shape, data: m.v_max.clone() }));
        }
    }
    for (path, a) in &agent.anchors().by_path {
        let shape = vec![a.fisher.len()];
        tensors.push((
            format!("ewc.fisher.{path}"),
            HostTensor { shape: shape.clone(), data: a.fisher.clone() },
        ));
        tensors
            .push((format!("ewc.weighted.{path}"), HostTensor { shape, data: a.weighted.clone() }));
    }
    let meta = Meta {
        format: FORMAT,
        net: agent.net.clone(),
        dqn: agent.dqn.clone(),
        counters: agent.counters,
        adam_step: agent.optim.step,
        rng: agent.rng.clone(),
        frozen_conv_layers: agent.frozen_conv_layers,
        frozen_head: agent.frozen_head,
        trainer,
        ewc_constants: agent
            .anchors()
            .by_path
            .iter()
            .map(|(p, a)| (p.clone(), a.constant))
            .collect(),
    };
    let json = serde_json::to_string(&meta).map_err(|e| Error::checkpoint(path, e.to_string()))?;
    let bytes = serialize(&tensors, Some(HashMap::from([("uga".to_string(), json)])))
        .map_err(|e| Error::checkpoint(path, e))?;
    crate::fsutil::write_atomic(path, &bytes)
}

fn read_tensors(path: &Path) -> Result<(NamedParams, Option<HashMap<String, String>>)> {
    let bytes = std::fs::read(path)
        .map_err(|e| Error::checkpoint(path, crate::error::describe_read_error(path, &e)))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| {
        Error::checkpoint(
            path,
            format!("not a readable safetensors file ({e}); it may be truncated or corrupt"),
        )
    })?;
    let (_, header) =
        SafeTensors::read_metadata(&bytes).map_err(|e| Error::checkpoint(path, e.to_string()))?;
    let mut out = NamedParams::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(Error::checkpoint(
                path,
                format!("tensor `{name}` is {:?}; uga reads f32", view.dtype()),
            ));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, HostTensor { shape: view.shape().to_vec(), data });
    }
    Ok((out, header.metadata().clone()))
}

impl Checkpoint {
    /// Reads a checkpoint written by [`save`].
    pub fn read(path: &Path) -> Result<Self> {
        if !path.exists() {
            return Err(Error::checkpoint(path, "does not exist"));
        }
        let (tensors, metadata) = read_tensors(path)?;
        let json = metadata
            .and_then(|m| m.get("uga").cloned())
            .ok_or_else(|| Error::checkpoint(path, "has no uga metadata; it is not a uga checkpoint (for a PyTorch encoder use `encoder = { import = ... }`)"))?;
        let meta: Meta = serde_json::from_str(&json)
            .map_err(|e| Error::checkpoint(path, format!("unreadable metadata: {e}")))?;
        if meta.format != FORMAT {
            return Err(Error::checkpoint(
                path,
                format!("format {} is not the format {FORMAT} this uga reads", meta.format),
            ));
        }
        Ok(Self { path: path.to_path_buf(), meta, tensors })
    }

    /// The online (trained) network's parameters.
    pub fn online(&self) -> NamedParams {
        self.prefixed("online.")
    }

    fn prefixed(&self, prefix: &str) -> NamedParams {
        self.tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(prefix).map(|p| (p.to_string(), v.clone())))
            .collect()
    }

    /// Rebuilds the agent exactly as it was saved.
    pub fn restore(&self, device: &burn::prelude::Device) -> Result<Agent> {
        let mut agent = Agent::new(self.meta.net.clone(), self.meta.dqn.clone(), device, 0);
        let err = |m: String| Error::checkpoint(&self.path, m);
        let (mut online, mut target) = (agent.online_params(), agent.target_params());
        params::merge_matching(&mut online, &self.online(), &["encoder", "head"]).map_err(err)?;
        params::merge_matching(&mut target, &self.prefixed("target."), &["encoder", "head"])
            .map_err(err)?;
        agent.set_params(online, target);
        agent.freeze(self.meta.frozen_conv_layers, self.meta.frozen_head);
        agent.counters = self.meta.counters;
        agent.rng = self.meta.rng.clone();
        agent.optim = optim::Adam { step: self.meta.adam_step, moments: Default::default() };
        for (path, m) in self.prefixed("adam.m.") {
            let v = self
                .tensors
                .get(&format!("adam.v.{path}"))
                .map(|t| t.data.clone())
                .unwrap_or_default();
            let v_max = self
                .tensors
                .get(&format!("adam.v_max.{path}"))
                .map(|t| t.data.clone())
                .unwrap_or_default();
            agent.optim.moments.insert(path, optim::Moments { m: m.data, v, v_max });
        }
        agent.set_anchors(self.ewc_anchors());
        Ok(agent)
    }

    /// The elastic-weight-consolidation anchors saved with the agent (empty if none).
    pub fn ewc_anchors(&self) -> crate::agent::ewc::Anchors {
        let mut anchors = crate::agent::ewc::Anchors::default();
        for (path, fisher) in self.prefixed("ewc.fisher.") {
            let weighted = self.tensors.get(&format!("ewc.weighted.{path}"));
            let anchor = crate::agent::ewc::Anchor {
                fisher: fisher.data,
                weighted: weighted.map(|t| t.data.clone()).unwrap_or_default(),
                constant: self.meta.ewc_constants.get(&path).copied().unwrap_or(0.0),
            };
            anchors.by_path.insert(path, anchor);
        }
        anchors
    }
}

/// PyTorch `nn.Sequential` names of the Nature CNN's convolutions (ReLUs at 1, 3, 5).
const TORCH_NAMES: [(&str, &str); 6] = [
    ("encoder.conv1.weight", "0.weight"),
    ("encoder.conv1.bias", "0.bias"),
    ("encoder.conv2.weight", "2.weight"),
    ("encoder.conv2.bias", "2.bias"),
    ("encoder.conv3.weight", "4.weight"),
    ("encoder.conv3.bias", "4.bias"),
];

/// Writes a checkpoint's encoder as safetensors. The Nature CNN goes under PyTorch's
/// `nn.Sequential` names (`0.weight`, ...):
/// `nn.Sequential(Conv2d(4,32,8,4), ReLU(), Conv2d(32,64,4,2), ReLU(), Conv2d(64,64,3,1), ReLU())`
/// loads it with `load_state_dict(safetensors.torch.load_file(path))`. Any other encoder goes
/// under its own parameter paths below `encoder.` (`stage1.conv.weight`, ...), the names of a
/// PyTorch module written with the same attribute names.
pub fn export_encoder(checkpoint: &Path, out: &Path) -> Result<()> {
    let ck = Checkpoint::read(checkpoint)?;
    let online = ck.online();
    let nature = TORCH_NAMES.iter().all(|(ours, _)| online.contains_key(*ours));
    let tensors: Vec<(String, HostTensor)> = if nature {
        TORCH_NAMES.iter().map(|(ours, torch)| (torch.to_string(), online[*ours].clone())).collect()
    } else {
        online
            .iter()
            .filter_map(|(k, t)| {
                k.strip_prefix("encoder.").map(|name| (name.to_string(), t.clone()))
            })
            .collect()
    };
    if tensors.is_empty() {
        return Err(Error::checkpoint(checkpoint, "has no encoder parameters"));
    }
    let bytes = serialize(&tensors, None).map_err(|e| Error::checkpoint(out, e))?;
    crate::fsutil::write_atomic(out, &bytes)
}

/// Reads an encoder saved as safetensors for a network with `encoder`: for the Nature CNN a
/// PyTorch state_dict ([`import_nature_encoder`]); for any other, the names
/// [`export_encoder`] writes, each below `encoder.` (the network's load checks paths and shapes).
pub fn import_encoder(path: &Path, encoder: crate::model::EncoderKind) -> Result<NamedParams> {
    if encoder == crate::model::EncoderKind::Nature {
        return import_nature_encoder(path);
    }
    let (tensors, _) = read_tensors(path)?;
    Ok(tensors.into_iter().map(|(k, t)| (format!("encoder.{k}"), t)).collect())
}

/// Reads a PyTorch Nature-CNN state_dict saved as safetensors and returns its three
/// convolutions as `encoder.*` parameters. The convolutions are the file's 4-d weights in
/// layer order (`0.weight`, `features.2.weight`, `conv1.weight`, ... all work), each with the
/// bias of the same name.
pub fn import_nature_encoder(path: &Path) -> Result<NamedParams> {
    let (tensors, _) = read_tensors(path)?;
    let mut convs: Vec<(&String, &HostTensor)> =
        tensors.iter().filter(|(k, t)| k.ends_with("weight") && t.shape.len() == 4).collect();
    // Layer order: by the numbers in the name, then the name.
    let key = |k: &str| -> (Vec<u64>, String) {
        let nums = k
            .split(|c: char| !c.is_ascii_digit())
            .filter(|s| !s.is_empty())
            .filter_map(|s| s.parse().ok())
            .collect();
        (nums, k.to_string())
    };
    convs.sort_by_key(|(k, _)| key(k));
    if convs.len() != 3 {
        return Err(Error::checkpoint(
            path,
            format!("has {} convolution weights; a Nature-CNN encoder has 3", convs.len()),
        ));
    }
    let mut out = NamedParams::new();
    for (i, (name, w)) in convs.iter().enumerate() {
        let bias_name = format!("{}bias", name.strip_suffix("weight").unwrap_or(name));
        let b = tensors
            .get(&bias_name)
            .ok_or_else(|| Error::checkpoint(path, format!("has `{name}` but no `{bias_name}`")))?;
        out.insert(format!("encoder.conv{}.weight", i + 1), (*w).clone());
        out.insert(format!("encoder.conv{}.bias", i + 1), b.clone());
    }
    Ok(out)
}
