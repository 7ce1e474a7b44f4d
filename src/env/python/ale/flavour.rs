//! Games in another mode or difficulty: `ALEInterface` envs with the vector env's
//! preprocessing redone in Rust.

use pyo3::prelude::*;

use super::copy_into;
use super::{ensure_ready, py_err};
use crate::Result;
use crate::env::GameSpec;
use crate::env::actions::ActionSet;
use crate::env::{EnvConfig, OBS_BYTES, StepBuffers, StepView, VecEnv};

/// A game in a mode or difficulty other than its default: ale-py's vector interface takes
/// none, so each env is an `ALEInterface` and the vector env's preprocessing (frame skip with
/// max-pool of the last two frames, INTER_AREA resize to 84x84, frame stack, no-op and FIRE
/// starts) is done here in Rust, step for step as ale-py's C++ does it. Slower than the vector
/// env (Python calls per env and frame, under the GIL), but the same observations.
pub struct AleFlavourEnv {
    spec: GameSpec,
    config: EnvConfig,
    envs: Vec<Py<PyAny>>,
    action_objs: Vec<Py<PyAny>>,
    fire: Py<PyAny>,
    noop: Py<PyAny>,
    has_fire: bool,
    screen_np: Py<PyAny>,
    raw: Vec<[Vec<u8>; 2]>,
    resize: crate::env::resize::AreaResize,
    rng: rand_pcg::Pcg32,
    elapsed: Vec<u64>,
    pending: Vec<u32>,
    lives: Vec<i32>,
    b: StepBuffers,
}

impl AleFlavourEnv {
    pub fn new(spec: &GameSpec, config: &EnvConfig) -> Result<Self> {
        ensure_ready()?;
        let n = config.num_envs;
        let made = Python::attach(|py| -> PyResult<_> {
            let ale_py = py.import("ale_py")?;
            let path =
                py.import("ale_py.roms")?.call_method1("get_rom_path", (spec.id.as_str(),))?;
            let mut envs = Vec::with_capacity(n);
            for _ in 0..n {
                let ale = ale_py.getattr("ALEInterface")?.call0()?;
                ale.call_method1("loadROM", (&path,))?;
                envs.push(ale.unbind());
            }
            let first = envs[0].bind(py);
            let set =
                if config.full_action_space { "getLegalActionSet" } else { "getMinimalActionSet" };
            let actions: Vec<Py<PyAny>> = first
                .call_method0(set)?
                .try_iter()?
                .map(|a| a.map(|a| a.unbind()))
                .collect::<PyResult<_>>()?;
            let action = ale_py.getattr("Action")?;
            let fire = action.getattr("FIRE")?;
            let has_fire = actions.iter().any(|a| a.bind(py).eq(&fire).unwrap_or(false));
            let screen = first.call_method0("getScreenGrayscale")?;
            let shape: Vec<usize> = screen.getattr("shape")?.extract()?;
            Ok((
                envs,
                actions,
                fire.unbind(),
                action.getattr("NOOP")?.unbind(),
                has_fire,
                screen.unbind(),
                (shape[0], shape[1]),
            ))
        })
        .map_err(py_err(format!("starting {n} {} environments", spec.name)))?;
        let (envs, action_objs, fire, noop, has_fire, screen_np, (h, w)) = made;
        let mut spec = spec.clone();
        if config.full_action_space {
            spec.actions = ActionSet::full();
        }
        Ok(Self {
            spec,
            config: config.clone(),
            envs,
            action_objs,
            fire,
            noop,
            has_fire,
            screen_np,
            raw: (0..n).map(|_| [vec![0; h * w], vec![0; h * w]]).collect(),
            resize: crate::env::resize::AreaResize::new(
                h,
                w,
                crate::env::FRAME_SIDE,
                crate::env::FRAME_SIDE,
            ),
            rng: rand::SeedableRng::seed_from_u64(0),
            elapsed: vec![0; n],
            pending: vec![0; n],
            lives: vec![0; n],
            b: StepBuffers::new(n),
        })
    }

    fn grab(&mut self, py: Python<'_>, i: usize, slot: usize) -> PyResult<()> {
        let buf = self.screen_np.bind(py);
        self.envs[i].bind(py).call_method1("getScreenGrayscale", (buf,))?;
        copy_into(buf, &mut self.raw[i][slot])
    }

    /// Max-pools the two raw frames, resizes, and pushes the result onto env `i`'s stack.
    fn push_frame(&mut self, i: usize) {
        let [a, b] = &mut self.raw[i];
        a.iter_mut().zip(b.iter()).for_each(|(x, &y)| *x = (*x).max(y));
        let obs = &mut self.b.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES];
        obs.copy_within(crate::env::FRAME_PIXELS.., 0);
        self.resize.apply(a, &mut obs[(crate::env::STACK - 1) * crate::env::FRAME_PIXELS..]);
    }

    fn start_episode(&mut self, py: Python<'_>, i: usize) -> PyResult<()> {
        use rand::Rng;
        let ale = self.envs[i].bind(py).clone();
        ale.call_method0("reset_game")?;
        let fire = self.config.fire_on_reset && self.has_fire;
        if fire {
            ale.call_method1("act", (self.fire.bind(py),))?;
        }
        let noop_max = self.config.noop_max.max(1);
        let mut noops = self.rng.random_range(0..noop_max) as i64 - i64::from(fire);
        while noops > 0 {
            ale.call_method1("act", (self.noop.bind(py),))?;
            if ale.call_method0("game_over")?.is_truthy()? {
                ale.call_method0("reset_game")?;
            }
            noops -= 1;
        }
        self.b.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES].fill(0);
        self.grab(py, i, 0)?;
        self.raw[i][1].fill(0);
        self.push_frame(i);
        self.elapsed[i] = 0;
        self.lives[i] = ale.call_method0("lives")?.extract()?;
        Ok(())
    }
}

impl VecEnv for AleFlavourEnv {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn reset(&mut self, seed: u64) -> Result<&[u8]> {
        let n = self.envs.len();
        self.rng = rand::SeedableRng::seed_from_u64(seed);
        let (mode, difficulty) = (self.config.mode, self.config.difficulty);
        let sticky = self.config.repeat_action_probability;
        Python::attach(|py| -> PyResult<()> {
            let path =
                py.import("ale_py.roms")?.call_method1("get_rom_path", (self.spec.id.as_str(),))?;
            for i in 0..n {
                let ale = self.envs[i].bind(py).clone();
                ale.call_method1(
                    "setInt",
                    ("random_seed", ((seed + i as u64) % (i32::MAX as u64)) as i64),
                )?;
                ale.call_method1("setFloat", ("repeat_action_probability", sticky))?;
                ale.call_method1("loadROM", (&path,))?;
                if let Some(m) = mode {
                    ale.call_method1("setMode", (m,))?;
                }
                if let Some(d) = difficulty {
                    ale.call_method1("setDifficulty", (d,))?;
                }
                self.start_episode(py, i)?;
            }
            Ok(())
        })
        .map_err(py_err(format!("resetting {}", self.spec.name)))?;
        Ok(self.b.restarted())
    }

    fn rgb_frame(&self, i: usize) -> Result<(usize, usize, Vec<u8>)> {
        Python::attach(|py| -> PyResult<(usize, usize, Vec<u8>)> {
            let rgb = self.envs[i].bind(py).call_method0("getScreenRGB")?;
            let shape: Vec<usize> = rgb.getattr("shape")?.extract()?;
            let mut out = vec![0u8; shape.iter().product()];
            copy_into(&rgb, &mut out)?;
            Ok((shape[1], shape[0], out))
        })
        .map_err(py_err(format!("reading the screen of {}", self.spec.name)))
    }

    fn send(&mut self, actions: &[u32]) -> Result<()> {
        // recv clamps each action into the game's set.
        crate::env::check_actions(actions, self.envs.len(), &self.spec)?;
        self.pending.copy_from_slice(actions);
        Ok(())
    }

    fn recv(&mut self) -> Result<StepView<'_>> {
        self.b.finished.clear();
        let n = self.envs.len();
        let skip = self.config.frame_skip.max(1) as usize;
        let max_frames = self.config.max_episode_frames as u64;
        Python::attach(|py| -> PyResult<()> {
            for i in 0..n {
                self.b.reset_flags[i] = std::mem::take(&mut self.b.needs_reset[i]);
                self.b.rewards[i] = 0.0;
                self.b.terminated[i] = false;
                self.b.truncated[i] = false;
                self.b.life_lost[i] = false;
                if self.b.reset_flags[i] {
                    self.start_episode(py, i)?;
                    continue;
                }
                let ale = self.envs[i].bind(py).clone();
                let a = (self.pending[i] as usize).min(self.action_objs.len() - 1);
                let action = self.action_objs[a].bind(py).clone();
                let mut reward = 0i64;
                let mut over = false;
                for k in (1..=skip).rev() {
                    reward += ale.call_method1("act", (&action,))?.extract::<i64>()?;
                    over = ale.call_method0("game_over")?.is_truthy()?;
                    self.elapsed[i] += 1;
                    if over || self.elapsed[i] >= max_frames {
                        break;
                    }
                    if k <= 2 {
                        self.grab(py, i, k - 1)?;
                    }
                }
                self.push_frame(i);
                let lives: i32 = ale.call_method0("lives")?.extract()?;
                self.b.life_lost[i] = lives < self.lives[i];
                self.lives[i] = lives;
                self.b.rewards[i] = reward as f32;
                self.b.counters.add(i, self.b.rewards[i]);
                self.b.terminated[i] = over;
                self.b.truncated[i] = !over && self.elapsed[i] >= max_frames;
                if over || self.b.truncated[i] {
                    self.b.needs_reset[i] = true;
                    let frames: u64 = ale.call_method0("getEpisodeFrameNumber")?.extract()?;
                    self.b.finished.push(self.b.counters.finish(i, frames, self.b.truncated[i]));
                }
            }
            Ok(())
        })
        .map_err(py_err(format!("stepping {}", self.spec.name)))?;
        Ok(self.b.view())
    }
}
