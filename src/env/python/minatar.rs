//! MinAtar's games through its `minatar` package (pure Python and numpy), installed on first use
//! beside ale-py. The package has no vector env, so a small driver of uga's own (below) holds the
//! `n` environments and steps them all in one call a batch, writing into numpy arrays that Rust
//! copies once. MinAtar's own semantics stay: its sticky actions (the previous action repeats
//! with `repeat_action_probability`, MinAtar's default 0.1), its difficulty ramping and its
//! episode ends; one agent step is one MinAtar frame (no frame skip, no no-op starts).

use std::ffi::CString;
use std::sync::OnceLock;

use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::PyModule;

use super::ale::copy_into;
use super::install::install_once;
use super::{PYTHON, ensure_ready, py_err, python_dir};
use crate::env::GameSpec;
use crate::env::minatar::{self, MINATAR_VERSION, MinAtarGame, PLANES};
use crate::env::{EnvConfig, ObsShape, StepBuffers, StepView, VecEnv};
use crate::{Error, Result};

/// The batched driver. Observations are written channels-first, padded to [`PLANES`], 255
/// where an object is (the network scales bytes by 1/255, so a present object is 1.0).
const DRIVER: &str = r#"
import logging
import numpy as np

# MinAtar warns at import when matplotlib is missing: it needs it only for its display window.
_disabled = logging.root.manager.disable
logging.disable(logging.WARNING)
try:
    from minatar import Environment
finally:
    logging.disable(_disabled)


class VecMinAtar:
    def __init__(self, game, n, sticky, actions, planes):
        self.envs = [Environment(game, sticky_action_prob=sticky) for _ in range(n)]
        self.actions = [int(a) for a in actions]
        self.obs = np.zeros((n, planes, 10, 10), dtype=np.uint8)
        self.rewards = np.zeros(n, dtype=np.float32)
        self.terminal = np.zeros(n, dtype=np.uint8)

    def _write(self, i):
        state = self.envs[i].state()
        c = state.shape[2]
        self.obs[i, :c] = np.moveaxis(state, 2, 0) * np.uint8(255)
        self.obs[i, c:] = 0

    def reset(self, seeds):
        for i, env in enumerate(self.envs):
            env.seed(int(seeds[i]))
            env.reset()
            self._write(i)
        return self.obs

    def step(self, acts, resets):
        for i, env in enumerate(self.envs):
            if resets[i]:
                env.reset()
                self.rewards[i] = 0.0
                self.terminal[i] = 0
            else:
                r, t = env.act(self.actions[acts[i]])
                self.rewards[i] = r
                self.terminal[i] = t
            self._write(i)
        return self.obs, self.rewards, self.terminal
"#;

/// One colour a plane, for recordings.
const PALETTE: [[u8; 3]; PLANES] = [
    [255, 215, 0],
    [0, 191, 255],
    [255, 99, 71],
    [50, 205, 50],
    [238, 130, 238],
    [255, 165, 0],
    [64, 224, 208],
    [220, 20, 60],
    [173, 255, 47],
    [245, 245, 245],
];

static READY: OnceLock<std::result::Result<(), (String, String)>> = OnceLock::new();

/// Installs the pinned MinAtar (the lock's `minatar` group, without the plotting packages it
/// lists) into [`python_dir`] beside ale-py unless it is there, and imports it once.
pub fn ensure_minatar() -> Result<()> {
    ensure_ready()?;
    let dir = python_dir();
    READY
        .get_or_init(|| {
            let by_hand = |reason: String| {
                let cmd = format!(
                    "{PYTHON} -m pip install --no-deps --target {} minatar=={MINATAR_VERSION}",
                    dir.display()
                );
                (reason, cmd)
            };
            let marker = format!("MinAtar-{MINATAR_VERSION}.dist-info");
            install_once("minatar", MINATAR_VERSION, &dir, &marker, by_hand)?;
            Python::attach(|py| driver(py).map(|_| ()))
                .map_err(|e| by_hand(Python::attach(|py| super::format_py_err(py, &e))))
        })
        .clone()
        .map_err(|(reason, command)| Error::Install { group: "minatar".into(), reason, command })
}

fn driver(py: Python<'_>) -> PyResult<Bound<'_, PyModule>> {
    static MODULE: OnceLock<Py<PyModule>> = OnceLock::new();
    if let Some(m) = MODULE.get() {
        return Ok(m.bind(py).clone());
    }
    let code = CString::new(DRIVER).expect("no NUL in the driver");
    let m = PyModule::from_code(py, &code, c"uga_minatar.py", c"uga_minatar")?;
    Ok(MODULE.get_or_init(|| m.unbind()).bind(py).clone())
}

/// `n` environments of one MinAtar game.
pub struct MinAtarVecEnv {
    spec: GameSpec,
    env: Py<PyAny>,
    actions_np: Py<PyAny>,
    resets_np: Py<PyAny>,
    n: usize,
    max_steps: u64,
    actions: Vec<i64>,
    flags: Vec<u8>,
    b: StepBuffers,
}

impl MinAtarVecEnv {
    pub fn new(spec: &GameSpec, config: &EnvConfig) -> Result<Self> {
        let game = MinAtarGame::of_id(&spec.id)
            .ok_or_else(|| Error::Invalid(format!("{} is not a MinAtar game", spec.name)))?;
        ensure_minatar()?;
        let mut spec = spec.clone();
        if config.full_action_space {
            spec.actions = minatar::full_actions();
        }
        // Head index -> MinAtar's own action index.
        let to_minatar: Vec<usize> = spec
            .actions
            .canonical_ids()
            .iter()
            .map(|c| minatar::ACTIONS.iter().position(|a| a == c).expect("a MinAtar action"))
            .collect();
        let n = config.num_envs;
        let (env, actions_np, resets_np) = Python::attach(|py| -> PyResult<_> {
            let np = py.import("numpy")?;
            let class = driver(py)?.getattr("VecMinAtar")?;
            let args = (game.module, n, config.repeat_action_probability, to_minatar, PLANES);
            let env = class.call1(args)?;
            let actions = np.call_method1("zeros", (n, np.getattr("int64")?))?;
            let resets = np.call_method1("zeros", (n, np.getattr("uint8")?))?;
            Ok((env.unbind(), actions.unbind(), resets.unbind()))
        })
        .map_err(py_err(format!("starting {n} environments of {}", spec.name)))?;
        Ok(Self {
            spec,
            env,
            actions_np,
            resets_np,
            n,
            max_steps: config.max_episode_frames.into(),
            actions: vec![0; n],
            flags: vec![0; n],
            b: StepBuffers::with_shape(n, ObsShape::MINATAR),
        })
    }
}

impl VecEnv for MinAtarVecEnv {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.n
    }

    fn reset(&mut self, seed: u64) -> Result<&[u8]> {
        let n = self.n;
        Python::attach(|py| -> PyResult<()> {
            // numpy's RandomState takes seeds below 2^32.
            let seeds: Vec<u64> = (0..n as u64).map(|i| (seed + i) % (1 << 32)).collect();
            let obs = self.env.bind(py).call_method1("reset", (seeds,))?;
            copy_into(&obs, &mut self.b.obs)
        })
        .map_err(py_err(format!("resetting {}", self.spec.name)))?;
        Ok(self.b.restarted())
    }

    fn send(&mut self, actions: &[u32]) -> Result<()> {
        let last = crate::env::check_actions(actions, self.n, &self.spec)?;
        self.actions.iter_mut().zip(actions).for_each(|(o, &a)| *o = a.min(last).into());
        Ok(())
    }

    /// Env `i`'s grid drawn 8 pixels a cell, each object plane in its own colour (the higher
    /// plane wins where two overlap, as MinAtar's own display does).
    fn rgb_frame(&self, i: usize) -> Result<(usize, usize, Vec<u8>)> {
        const CELL: usize = 8;
        let (side, bytes) = (ObsShape::MINATAR.side, ObsShape::MINATAR.bytes());
        let obs = &self.b.obs[i * bytes..][..bytes];
        let px = side * CELL;
        let mut rgb = vec![0u8; px * px * 3];
        for (p, pixel) in rgb.chunks_exact_mut(3).enumerate() {
            let cell = p / px / CELL * side + p % px / CELL;
            let top = (0..PLANES).rev().find(|&plane| obs[plane * side * side + cell] != 0);
            if let Some(plane) = top {
                pixel.copy_from_slice(&PALETTE[plane]);
            }
        }
        Ok((px, px, rgb))
    }

    fn recv(&mut self) -> Result<StepView<'_>> {
        // The resets go to Python through `flags`, which the step's terminations then fill.
        self.flags.iter_mut().zip(&self.b.needs_reset).for_each(|(f, &r)| *f = u8::from(r));
        Python::attach(|py| -> PyResult<()> {
            let (a, r) = (self.actions_np.bind(py), self.resets_np.bind(py));
            PyBuffer::<i64>::get(a)?.copy_from_slice(py, &self.actions)?;
            PyBuffer::<u8>::get(r)?.copy_from_slice(py, &self.flags)?;
            let res = self.env.bind(py).call_method1("step", (a, r))?;
            copy_into(&res.get_item(0)?, &mut self.b.obs)?;
            copy_into(&res.get_item(1)?, &mut self.b.rewards)?;
            copy_into(&res.get_item(2)?, &mut self.flags)
        })
        .map_err(py_err(format!("stepping {}", self.spec.name)))?;
        self.b.finished.clear();
        for i in 0..self.n {
            self.b.reset_flags[i] = std::mem::take(&mut self.b.needs_reset[i]);
            self.b.life_lost[i] = false;
            self.b.terminated[i] = false;
            self.b.truncated[i] = false;
            if self.b.reset_flags[i] {
                continue;
            }
            self.b.counters.add(i, self.b.rewards[i]);
            let steps = self.b.counters.steps[i];
            self.b.terminated[i] = self.flags[i] != 0;
            self.b.truncated[i] = !self.b.terminated[i] && steps >= self.max_steps;
            if self.b.terminated[i] || self.b.truncated[i] {
                self.b.needs_reset[i] = true;
                self.b.finished.push(self.b.counters.finish(i, steps, self.b.truncated[i]));
            }
        }
        Ok(self.b.view())
    }
}
