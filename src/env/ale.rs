//! Atari games through ale-py. This is the only module that touches Python (pyo3).
//!
//! The step loop drives ale-py's native C++ vector interface (`ALEVectorInterface`, the engine
//! behind `AtariVectorEnv`): emulation, frame skip, max-pooling, resizing, grayscale and frame
//! stacking run in its C++ threads. Per batched step Rust makes two Python calls (`send`,
//! `recv`) and copies each returned array once into its own buffers; nothing per env or per
//! pixel goes through Python. Rewards come back unclipped, so raw game scores are exact; the
//! learner clips on the Rust side.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::actions::{ActionSet, canonical_id};
use super::games::{GameKind, GameSpec, display_name};
use super::{EnvConfig, EpisodeCounters, OBS_BYTES, StepBuffers, StepView, VecEnv};
use crate::{Error, Result};

/// The ale-py release uga is built and tested against.
pub const ALE_PY_VERSION: &str = "0.12.1";

/// The Python interpreter pyo3 was linked against; pip must install for this one.
const PYTHON: &str = env!("UGA_PYTHON");

type Notice = Box<dyn Fn(&str) + Send + Sync>;
static NOTICE: OnceLock<Notice> = OnceLock::new();
static READY: OnceLock<std::result::Result<(), String>> = OnceLock::new();
static SPECS: OnceLock<Mutex<HashMap<String, GameSpec>>> = OnceLock::new();
static ROM_IDS: OnceLock<Vec<String>> = OnceLock::new();

/// Lets the application say something when ale-py is installed on first use (the library
/// itself never prints).
pub fn set_notice_handler(f: impl Fn(&str) + Send + Sync + 'static) {
    let _ = NOTICE.set(Box::new(f));
}

/// Where uga keeps its own Python packages: `$UGA_HOME/python`, by default `.uga/python` in the
/// project directory.
pub fn python_dir() -> PathBuf {
    crate::uga_home().join("python")
}

fn install_command(dir: &std::path::Path) -> String {
    format!("{PYTHON} -m pip install --target {} ale-py=={ALE_PY_VERSION}", dir.display())
}

/// Installs the pinned ale-py into [`python_dir`] unless it is there, then puts that directory
/// first on the embedded interpreter's `sys.path`.
pub fn ensure_ready() -> Result<()> {
    let dir = python_dir();
    READY
        .get_or_init(|| {
            let marker = dir.join(format!("ale_py-{ALE_PY_VERSION}.dist-info"));
            // Runs of a sweep start together: one installs, the others wait for it.
            let _lock = if marker.exists() { None } else { Some(install_lock(&dir)?) };
            if !marker.exists() {
                if let Some(n) = NOTICE.get() {
                    n(&format!(
                        "installing ale-py {ALE_PY_VERSION} into {} (first use only)",
                        dir.display()
                    ));
                }
                pip(&dir, &[&format!("ale-py=={ALE_PY_VERSION}")])?;
                if !marker.exists() {
                    return Err(format!("pip ran but {} is missing", marker.display()));
                }
            }
            Python::attach(|py| -> PyResult<()> {
                let sys = py.import("sys")?;
                let path = sys.getattr("path")?.cast_into::<PyList>()?;
                path.insert(0, dir.to_string_lossy().as_ref())?;
                let ale = py.import("ale_py")?;
                ale.getattr("ALEInterface")?.call_method1(
                    "setLoggerMode",
                    (ale.getattr("LoggerMode")?.getattr("Error")?,),
                )?;
                Ok(())
            })
            .map_err(|e| Python::attach(|py| format_py_err(py, &e)))
        })
        .clone()
        .map_err(|reason| Error::AleSetup { reason, command: install_command(&dir) })
}

/// An exclusive lock on `DIR.lock` beside an install directory, held while the value lives
/// (closing the file releases it).
fn install_lock(dir: &Path) -> std::result::Result<std::fs::File, String> {
    use std::os::fd::AsRawFd;
    let mut path = dir.as_os_str().to_owned();
    path.push(".lock");
    let path = PathBuf::from(path);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
    }
    let file = std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    // SAFETY: flock on a descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } != 0 {
        return Err(format!("{}: {}", path.display(), std::io::Error::last_os_error()));
    }
    Ok(file)
}

fn format_py_err(py: Python<'_>, err: &PyErr) -> String {
    let tb = err.traceback(py).and_then(|t| t.format().ok()).unwrap_or_default();
    format!("{tb}{err}")
}

fn py_err(context: impl Into<String>) -> impl FnOnce(PyErr) -> Error {
    let context = context.into();
    move |e| Error::Python { context, message: Python::attach(|py| format_py_err(py, &e)) }
}

/// Every ROM id ale-py ships, snake_case.
pub fn rom_ids() -> Result<Vec<String>> {
    if let Some(ids) = ROM_IDS.get() {
        return Ok(ids.clone());
    }
    ensure_ready()?;
    let ids: Vec<String> =
        Python::attach(|py| py.import("ale_py.roms")?.call_method0("get_all_rom_ids")?.extract())
            .map_err(py_err("listing ROMs"))?;
    Ok(ROM_IDS.get_or_init(|| ids).clone())
}

/// Loads a ROM once to read its minimal action set, modes and difficulties.
pub fn game_spec(id: &str) -> Result<GameSpec> {
    let cache = SPECS.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(s) = cache.lock().unwrap().get(id) {
        return Ok(s.clone());
    }
    ensure_ready()?;
    let spec = Python::attach(|py| -> PyResult<Option<GameSpec>> {
        let ale_py = py.import("ale_py")?;
        let path = py.import("ale_py.roms")?.call_method1("get_rom_path", (id,))?;
        let ale = ale_py.getattr("ALEInterface")?.call0()?;
        // Loading an unsupported ROM makes ALE exit the process; ask first.
        if !ale.call_method1("isSupportedROM", (&path,))?.is_truthy()? {
            return Ok(None);
        }
        ale.call_method1("loadROM", (&path,))?;
        let mut actions = Vec::new();
        for a in ale.call_method0("getMinimalActionSet")?.try_iter()? {
            let name: String = a?.getattr("name")?.extract()?;
            actions.push(canonical_id(&name).unwrap_or(0));
        }
        Ok(Some(GameSpec {
            id: id.to_string(),
            name: display_name(id),
            kind: GameKind::Atari,
            actions: ActionSet::new(actions),
            modes: ale.call_method0("getAvailableModes")?.extract()?,
            difficulties: ale.call_method0("getAvailableDifficulties")?.extract()?,
        }))
    })
    .map_err(py_err(format!("loading the ROM of {}", display_name(id))))?
    .ok_or_else(|| {
        Error::Invalid(format!(
            "{} ships with ale-py but ALE cannot run it (unsupported ROM)",
            display_name(id)
        ))
    })?;
    cache.lock().unwrap().insert(id.to_string(), spec.clone());
    Ok(spec)
}

/// Every playable Atari game, cached on disk after the first listing (loading 100 ROMs takes a
/// while).
pub fn catalog() -> Result<Vec<GameSpec>> {
    let cache = crate::uga_home().join(format!("catalog-ale-{ALE_PY_VERSION}.json"));
    if let Ok(text) = std::fs::read_to_string(&cache)
        && let Ok(specs) = serde_json::from_str::<Vec<GameSpec>>(&text)
    {
        return Ok(specs);
    }
    let mut specs = Vec::new();
    for id in rom_ids()? {
        if let Ok(s) = game_spec(&id) {
            specs.push(s);
        }
    }
    if let Ok(text) = serde_json::to_string(&specs) {
        let _ = crate::fsutil::write_atomic(&cache, text.as_bytes());
    }
    Ok(specs)
}

/// `n` Atari games of one ROM stepped by ale-py's C++ vector interface.
pub struct AleVecEnv {
    spec: GameSpec,
    env: Py<PyAny>,
    actions_np: Py<PyAny>,
    paddle_np: Py<PyAny>,
    n: usize,
    max_frames: u64,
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
            kw.set_item("stack_num", super::STACK)?;
            kw.set_item("img_height", super::FRAME_SIDE)?;
            kw.set_item("img_width", super::FRAME_SIDE)?;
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

fn copy_into<T: pyo3::buffer::Element + Copy>(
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
        self.b.needs_reset.fill(false);
        self.b.counters = EpisodeCounters::new(n);
        Ok(&self.b.obs)
    }

    fn send(&mut self, actions: &[u32]) -> Result<()> {
        if actions.len() != self.n {
            return Err(Error::Invalid(format!(
                "{} actions sent to {} environments of {}",
                actions.len(),
                self.n,
                self.spec.name
            )));
        }
        let limit = self.spec.actions.len() as u32;
        let acts: Vec<i32> = actions.iter().map(|&a| a.min(limit - 1) as i32).collect();
        Python::attach(|py| -> PyResult<()> {
            let a = self.actions_np.bind(py);
            PyBuffer::<i32>::get(a)?.copy_from_slice(py, &acts)?;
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
    resize: super::resize::AreaResize,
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
            resize: super::resize::AreaResize::new(h, w, super::FRAME_SIDE, super::FRAME_SIDE),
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
        obs.copy_within(super::FRAME_PIXELS.., 0);
        self.resize.apply(a, &mut obs[(super::STACK - 1) * super::FRAME_PIXELS..]);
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
        self.b.needs_reset.fill(false);
        self.b.counters = EpisodeCounters::new(n);
        Ok(&self.b.obs)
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
        if actions.len() != self.envs.len() {
            return Err(Error::Invalid(format!(
                "{} actions sent to {} environments of {}",
                actions.len(),
                self.envs.len(),
                self.spec.name
            )));
        }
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

/// ale-py's Python `AtariVectorEnv` (the reference side of the benchmarks) needs gymnasium.
pub fn ensure_gymnasium() -> Result<()> {
    ensure_ready()?;
    let dir = python_dir();
    if !dir.join("gymnasium").exists() {
        pip_install(&dir, "gymnasium")?;
    }
    Ok(())
}

/// `python -m pip install --target DIR SPEC` with uga's interpreter.
pub fn pip_install(dir: &Path, spec: &str) -> Result<()> {
    pip_install_all(dir, &[spec])
}

/// Several packages in one `pip install`, so that pip resolves them together.
pub fn pip_install_all(dir: &Path, specs: &[&str]) -> Result<()> {
    pip(dir, specs).map_err(|reason| Error::AleSetup {
        reason,
        command: format!("{PYTHON} -m pip install --target {} {}", dir.display(), specs.join(" ")),
    })
}

/// `pip install --target DIR SPEC`, each line pip prints (what it collects, downloads and
/// installs) passed on to the notice handler as it comes, so that a long install shows where it
/// is.
fn pip(dir: &Path, specs: &[&str]) -> std::result::Result<(), String> {
    use std::io::BufRead;
    let mut child = std::process::Command::new(PYTHON)
        .args([
            "-m",
            "pip",
            "install",
            "--progress-bar",
            "off",
            "--disable-pip-version-check",
            "--no-warn-script-location",
            "--target",
        ])
        .arg(dir)
        .args(specs)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("could not run {PYTHON}: {e}"))?;
    let stderr = child.stderr.take().expect("piped");
    let errors = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let stdout = child.stdout.take().expect("piped");
    for line in std::io::BufReader::new(stdout).lines().map_while(|l| l.ok()) {
        let line = line.trim();
        let worth_saying = ["Collecting", "Downloading", "Installing", "Successfully"];
        if let Some(n) = NOTICE.get()
            && worth_saying.iter().any(|w| line.starts_with(w))
        {
            n(&format!("pip: {line}"));
        }
    }
    let status = child.wait().map_err(|e| format!("pip did not finish: {e}"))?;
    let errors = errors.join().unwrap_or_default();
    if !status.success() {
        return Err(format!("pip failed:\n{}", errors.trim()));
    }
    Ok(())
}

/// Says, before a long install starts, what it installs, where and roughly how big it is.
pub fn announce_install(what: &str) {
    if let Some(n) = NOTICE.get() {
        n(what);
    }
}

/// The Python interpreter uga runs ale-py in.
pub fn python_executable() -> &'static str {
    PYTHON
}

/// ale-py's own `AtariVectorEnv` (its Python wrapper over the same C++ vector interface): the
/// reference uga's env path is measured against. Seeded and stepped like an [`AleVecEnv`]
/// given the same actions, it plays the same games.
pub struct ReferenceVectorEnv {
    env: Py<PyAny>,
    run: Py<PyAny>,
    n: usize,
}

impl ReferenceVectorEnv {
    /// `num_envs` envs of `game_id` with the settings [`AleVecEnv`] uses by default (sticky
    /// actions 0.25, raw rewards), reset with `seed` as [`VecEnv::reset`] does.
    pub fn new(game_id: &str, num_envs: usize, num_threads: usize, seed: u32) -> Result<Self> {
        ensure_gymnasium()?;
        Python::attach(|py| -> PyResult<Self> {
            let code = std::ffi::CString::new(format!(
                "import time, numpy as np, ale_py, ale_py._ale_py\n\
                 ale_py.ALEVectorInterface = ale_py._ale_py.ALEVectorInterface\n\
                 from ale_py.vector_env import AtariVectorEnv\n\
                 env = AtariVectorEnv('{game_id}', {num_envs}, num_threads={num_threads}, repeat_action_probability=0.25, reward_clipping=False)\n\
                 env.reset(seed={seed})\n\
                 def run(actions):\n\
                 \x20   acts = np.asarray(actions, dtype=np.int32).reshape(-1, {num_envs})\n\
                 \x20   t0 = time.perf_counter()\n\
                 \x20   for a in acts: env.step(a)\n\
                 \x20   return time.perf_counter() - t0\n"
            ))
            .expect("no NUL in code");
            let locals = PyDict::new(py);
            py.run(&code, Some(&locals), Some(&locals))?;
            let get = |k: &str| -> PyResult<Py<PyAny>> { Ok(locals.get_item(k)?.expect("defined by the code above").unbind()) };
            Ok(Self { env: get("env")?, run: get("run")?, n: num_envs })
        })
        .map_err(py_err(format!("starting ale-py's AtariVectorEnv for {game_id}")))
    }

    /// Steps all envs once per `num_envs` actions of `actions`; returns the seconds the steps
    /// took (converting the actions is not timed).
    pub fn step_for(&mut self, actions: &[u32]) -> Result<f64> {
        assert_eq!(actions.len() % self.n, 0, "whole steps of actions");
        Python::attach(|py| self.run.bind(py).call1((actions.to_vec(),))?.extract())
            .map_err(py_err("stepping ale-py's AtariVectorEnv"))
    }
}

impl Drop for ReferenceVectorEnv {
    fn drop(&mut self) {
        Python::attach(|py| {
            let _ = self.env.bind(py).call_method0("close");
        });
    }
}
