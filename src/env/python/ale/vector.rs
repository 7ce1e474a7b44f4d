//! ale-py's native C++ vector env, stepped with two Python calls a batch.

use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::{ensure_ready, py_err};
use crate::Result;
use crate::env::GameSpec;
use crate::env::actions::ActionSet;
use crate::env::{EnvConfig, StepBuffers, StepView, VecEnv};

/// `n` Atari games of one ROM stepped by ale-py's C++ vector interface.
pub struct AleVecEnv {
    spec: GameSpec,
    env: Py<PyAny>,
    actions_np: Py<PyAny>,
    paddle_np: Py<PyAny>,
    n: usize,
    max_frames: u64,
    /// The step's actions as ale-py takes them, kept between steps.
    acts: Vec<i32>,
    raw_rewards: Vec<i32>,
    flags: Vec<u8>,
    lives: Vec<i32>,
    new_lives: Vec<i32>,
    episode_frames: Vec<i32>,
    /// The last `recv`'s observation array, lent out as is (no copy of n x 28 KB per step).
    obs_array: Option<PyBuffer<u8>>,
    b: StepBuffers,
}

impl AleVecEnv {
    pub fn new(spec: &GameSpec, config: &EnvConfig) -> Result<Self> {
        ensure_ready()?;
        let n = config.num_envs;
        let (env, actions_np, paddle_np) = Python::attach(|py| -> PyResult<_> {
            let np = py.import("numpy")?;
            let path =
                py.import("ale_py.roms")?.call_method1("get_rom_path", (spec.id.as_str(),))?;
            let kw = PyDict::new(py);
            kw.set_item("rom_path", path)?;
            kw.set_item("num_envs", n)?;
            kw.set_item("frame_skip", config.frame_skip)?;
            kw.set_item("stack_num", crate::env::STACK)?;
            kw.set_item("img_height", crate::env::FRAME_SIDE)?;
            kw.set_item("img_width", crate::env::FRAME_SIDE)?;
            kw.set_item("grayscale", true)?;
            kw.set_item("maxpool", true)?;
            kw.set_item("noop_max", config.noop_max)?;
            kw.set_item("use_fire_reset", config.fire_on_reset)?;
            kw.set_item("episodic_life", false)?;
            kw.set_item("life_loss_info", false)?;
            kw.set_item("reward_clipping", false)?;
            kw.set_item("max_episode_steps", config.max_episode_frames)?;
            kw.set_item("repeat_action_probability", config.repeat_action_probability)?;
            kw.set_item("full_action_space", config.full_action_space)?;
            kw.set_item("batch_size", 0)?;
            kw.set_item("num_threads", config.num_threads)?;
            kw.set_item("thread_affinity_offset", -1)?;
            kw.set_item("autoreset_mode", "NextStep")?;
            let env =
                py.import("ale_py._ale_py")?.getattr("ALEVectorInterface")?.call((), Some(&kw))?;
            let actions = np.call_method1("zeros", (n, np.getattr("int32")?))?;
            let paddle = np.call_method1("ones", (n, np.getattr("float32")?))?;
            Ok((env.unbind(), actions.unbind(), paddle.unbind()))
        })
        .map_err(py_err(format!("starting {} environments of {}", n, spec.name)))?;
        let mut spec = spec.clone();
        if config.full_action_space {
            spec.actions = ActionSet::full();
        }
        Ok(Self {
            spec,
            env,
            actions_np,
            paddle_np,
            n,
            max_frames: config.max_episode_frames as u64,
            acts: vec![0; n],
            raw_rewards: vec![0; n],
            flags: vec![0; n],
            lives: vec![0; n],
            new_lives: vec![0; n],
            episode_frames: vec![0; n],
            obs_array: None,
            b: StepBuffers::new(n),
        })
    }
}

pub(crate) fn copy_into<T: pyo3::buffer::Element + Copy>(
    obj: &Bound<'_, PyAny>,
    out: &mut [T],
) -> PyResult<()> {
    PyBuffer::<T>::get(obj)?.copy_to_slice(obj.py(), out)
}

impl VecEnv for AleVecEnv {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.n
    }

    fn reset(&mut self, seed: u64) -> Result<&[u8]> {
        let n = self.n;
        Python::attach(|py| -> PyResult<()> {
            let np = py.import("numpy")?;
            let int32 = np.getattr("int32")?;
            let idx = np.call_method1("arange", (n,))?.call_method1("astype", (&int32,))?;
            // ALE seeds are C ints.
            let seed = (seed % (i32::MAX as u64 / 2)) as i64;
            let seeds = np
                .call_method1("arange", (seed, seed + n as i64))?
                .call_method1("astype", (&int32,))?;
            let res = self.env.bind(py).call_method1("reset", (idx, seeds))?;
            copy_into(&res.get_item(0)?, &mut self.b.obs)?;
            copy_into(&res.get_item(1)?.get_item("lives")?, &mut self.lives)?;
            Ok(())
        })
        .map_err(py_err(format!("resetting {}", self.spec.name)))?;
        Ok(self.b.restarted())
    }

    fn send(&mut self, actions: &[u32]) -> Result<()> {
        let last = crate::env::check_actions(actions, self.n, &self.spec)?;
        self.acts.iter_mut().zip(actions).for_each(|(o, &a)| *o = a.min(last) as i32);
        Python::attach(|py| -> PyResult<()> {
            let a = self.actions_np.bind(py);
            PyBuffer::<i32>::get(a)?.copy_from_slice(py, &self.acts)?;
            self.env.bind(py).call_method1("send", (a, self.paddle_np.bind(py)))?;
            Ok(())
        })
        .map_err(py_err(format!("stepping {}", self.spec.name)))
    }

    fn recv(&mut self) -> Result<StepView<'_>> {
        Python::attach(|py| -> PyResult<()> {
            let res = self.env.bind(py).call_method0("recv")?;
            let obs = PyBuffer::<u8>::get(&res.get_item(0)?)?;
            self.obs_array = None;
            if obs.is_c_contiguous() && obs.item_count() == self.b.obs.len() {
                self.obs_array = Some(obs);
            } else {
                obs.copy_to_slice(py, &mut self.b.obs)?;
            }
            copy_into(&res.get_item(1)?, &mut self.raw_rewards)?;
            let u8_type = py.import("numpy")?.getattr("uint8")?;
            copy_into(&res.get_item(2)?.call_method1("view", (&u8_type,))?, &mut self.flags)?;
            self.b.terminated.iter_mut().zip(&self.flags).for_each(|(t, &f)| *t = f != 0);
            copy_into(&res.get_item(3)?.call_method1("view", (&u8_type,))?, &mut self.flags)?;
            self.b.truncated.iter_mut().zip(&self.flags).for_each(|(t, &f)| *t = f != 0);
            let info = res.get_item(4)?;
            copy_into(&info.get_item("lives")?, &mut self.new_lives)?;
            copy_into(&info.get_item("episode_frame_number")?, &mut self.episode_frames)?;
            Ok(())
        })
        .map_err(py_err(format!("stepping {}", self.spec.name)))?;
        self.b.finished.clear();
        for i in 0..self.n {
            self.b.rewards[i] = self.raw_rewards[i] as f32;
            self.b.reset_flags[i] = std::mem::take(&mut self.b.needs_reset[i]);
            if self.b.reset_flags[i] {
                self.b.life_lost[i] = false;
                self.lives[i] = self.new_lives[i];
                continue;
            }
            self.b.life_lost[i] = self.new_lives[i] < self.lives[i];
            self.lives[i] = self.new_lives[i];
            self.b.counters.add(i, self.b.rewards[i]);
            let frames = self.episode_frames[i] as u64;
            // ALE flags the cap as truncation; a cap hit on the game's last frame counts as both.
            let truncated =
                self.b.truncated[i] || (!self.b.terminated[i] && frames >= self.max_frames);
            self.b.truncated[i] = truncated && !self.b.terminated[i];
            if self.b.terminated[i] || self.b.truncated[i] {
                self.b.needs_reset[i] = true;
                self.b.finished.push(self.b.counters.finish(i, frames, self.b.truncated[i]));
            }
        }
        let mut view = self.b.view();
        if let Some(obs) = &self.obs_array {
            // SAFETY: the buffer is C-contiguous u8 of this length (checked in `recv`); holding
            // the `PyBuffer` keeps the array and its memory alive, and only this env has it.
            view.obs =
                unsafe { std::slice::from_raw_parts(obs.buf_ptr() as *const u8, obs.item_count()) };
        }
        Ok(view)
    }
}
