//! Toy games in pure Rust: small, seeded, deterministic shooters that render the same 84x84
//! grayscale frames and use the same 6-action layout as SpaceInvaders (NOOP, FIRE, RIGHT, LEFT,
//! RIGHTFIRE, LEFTFIRE). They share a player paddle at the bottom and falling or moving
//! objects, so an encoder learned on two of them helps on the third. They run far faster than
//! an emulator, which is what lets learning, transfer and zero-shot play be tested in seconds.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg32;

use super::actions::{ActionSet, SHOOTER_LAYOUT};
pub use super::spec::ToyGame;
use super::spec::{GameKind, GameSpec};
use super::{EnvConfig, FRAME_PIXELS, FRAME_SIDE, OBS_BYTES, STACK, StepBuffers, StepView, VecEnv};

const SIDE: i32 = FRAME_SIDE as i32;
const PADDLE_W: i32 = 14;
const PADDLE_H: i32 = 4;
const PADDLE_Y: i32 = SIDE - 6;
const PADDLE_SPEED: i32 = 4;
const OBJ: i32 = 6;
const FALL_SPEED: i32 = 4;
const BULLET_SPEED: i32 = 6;
const TARGET_Y: i32 = 8;
const CATCH_OBJECTS: u32 = 10;
const DODGE_ROCKS: u32 = 20;
const DODGE_LIVES: u32 = 3;
const SHOOT_AMMO: u32 = 15;

const PADDLE_SHADE: u8 = 200;
const OBJECT_SHADE: u8 = 255;
const BULLET_SHADE: u8 = 150;

impl ToyGame {
    pub const ALL: [ToyGame; 3] = [ToyGame::Catch, ToyGame::Dodge, ToyGame::Shoot];

    pub fn id(self) -> &'static str {
        match self {
            ToyGame::Catch => "toy_catch",
            ToyGame::Dodge => "toy_dodge",
            ToyGame::Shoot => "toy_shoot",
        }
    }

    pub fn spec(self) -> GameSpec {
        GameSpec {
            id: self.id().to_string(),
            name: super::spec::display_name(self.id()),
            kind: GameKind::Toy(self),
            actions: ActionSet::new(SHOOTER_LAYOUT.to_vec()),
            modes: vec![0],
            difficulties: vec![0],
        }
    }
}

/// One toy game in progress.
#[derive(Debug, Clone)]
pub struct ToyState {
    game: ToyGame,
    rng: Pcg32,
    player_x: i32,
    /// Falling objects (Catch, Dodge) or the target (Shoot), top-left corners.
    objects: Vec<(i32, i32)>,
    target_vx: i32,
    bullet: Option<(i32, i32)>,
    /// Objects or rocks still to come; shots left in Shoot.
    remaining: u32,
    lives: u32,
    /// Steps until the next rock appears (Dodge).
    spawn_in: u32,
}

/// Result of one toy step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToyStep {
    pub reward: f32,
    pub terminated: bool,
    pub life_lost: bool,
}

impl ToyState {
    pub fn new(game: ToyGame, seed: u64) -> Self {
        let mut s = Self {
            game,
            rng: Pcg32::seed_from_u64(seed),
            player_x: 0,
            objects: Vec::new(),
            target_vx: 0,
            bullet: None,
            remaining: 0,
            lives: 0,
            spawn_in: 0,
        };
        s.reset();
        s
    }

    /// Starts a new episode, continuing the same random stream.
    pub fn reset(&mut self) {
        self.player_x = (SIDE - PADDLE_W) / 2;
        self.objects.clear();
        self.bullet = None;
        self.lives = DODGE_LIVES;
        self.spawn_in = 0;
        match self.game {
            ToyGame::Catch => {
                self.remaining = CATCH_OBJECTS - 1;
                self.spawn_falling();
            }
            ToyGame::Dodge => {
                self.remaining = DODGE_ROCKS - 1;
                self.spawn_falling();
                self.spawn_in = 10;
            }
            ToyGame::Shoot => {
                self.remaining = SHOOT_AMMO;
                self.spawn_target();
            }
        }
    }

    fn spawn_falling(&mut self) {
        let x = self.rng.random_range(0..=SIDE - OBJ);
        self.objects.push((x, 0));
    }

    fn spawn_target(&mut self) {
        let x = self.rng.random_range(0..=SIDE - OBJ - 2);
        self.objects = vec![(x, TARGET_Y)];
        self.target_vx = if self.rng.random_bool(0.5) { 2 } else { -2 };
    }

    fn paddle_overlaps(&self, x: i32) -> bool {
        x + OBJ > self.player_x && x < self.player_x + PADDLE_W
    }

    /// One agent step; `action` indexes the 6-action shooter layout.
    pub fn step(&mut self, action: u32) -> ToyStep {
        let (dx, fire) = match action {
            1 => (0, true),
            2 => (PADDLE_SPEED, false),
            3 => (-PADDLE_SPEED, false),
            4 => (PADDLE_SPEED, true),
            5 => (-PADDLE_SPEED, true),
            _ => (0, false),
        };
        self.player_x = (self.player_x + dx).clamp(0, SIDE - PADDLE_W);
        let mut out = ToyStep { reward: 0.0, terminated: false, life_lost: false };
        match self.game {
            ToyGame::Catch => {
                let (x, y) = &mut self.objects[0];
                *y += FALL_SPEED;
                if *y + OBJ >= PADDLE_Y {
                    let x = *x;
                    out.reward = if self.paddle_overlaps(x) { 1.0 } else { -1.0 };
                    self.objects.clear();
                    if self.remaining == 0 {
                        out.terminated = true;
                    } else {
                        self.remaining -= 1;
                        self.spawn_falling();
                    }
                }
            }
            ToyGame::Dodge => {
                for o in &mut self.objects {
                    o.1 += FALL_SPEED;
                }
                let mut i = 0;
                while i < self.objects.len() {
                    let (x, y) = self.objects[i];
                    if y + OBJ >= PADDLE_Y {
                        if self.paddle_overlaps(x) {
                            out.reward -= 1.0;
                            out.life_lost = true;
                            self.lives -= 1;
                        } else {
                            out.reward += 1.0;
                        }
                        self.objects.swap_remove(i);
                    } else {
                        i += 1;
                    }
                }
                if self.spawn_in == 0 && self.remaining > 0 {
                    self.remaining -= 1;
                    self.spawn_falling();
                    self.spawn_in = self.rng.random_range(6..14);
                } else {
                    self.spawn_in = self.spawn_in.saturating_sub(1);
                }
                out.terminated =
                    self.lives == 0 || (self.remaining == 0 && self.objects.is_empty());
            }
            ToyGame::Shoot => {
                let (tx, _) = &mut self.objects[0];
                *tx += self.target_vx;
                if *tx <= 0 || *tx >= SIDE - OBJ - 2 {
                    *tx = (*tx).clamp(0, SIDE - OBJ - 2);
                    self.target_vx = -self.target_vx;
                }
                if let Some((bx, by)) = &mut self.bullet {
                    *by -= BULLET_SPEED;
                    let (tx, ty) = self.objects[0];
                    let (bx, by) = (*bx, *by);
                    if by <= ty + OBJ && by + 4 >= ty && bx + 2 > tx && bx < tx + OBJ + 2 {
                        out.reward = 1.0;
                        self.bullet = None;
                        self.spawn_target();
                    } else if by < 0 {
                        self.bullet = None;
                    }
                } else if fire && self.remaining > 0 {
                    self.remaining -= 1;
                    self.bullet = Some((self.player_x + PADDLE_W / 2 - 1, PADDLE_Y - 4));
                }
                out.terminated = self.remaining == 0 && self.bullet.is_none();
            }
        }
        out
    }

    /// Draws the current screen into an 84x84 frame.
    pub fn render(&self, frame: &mut [u8]) {
        frame.fill(0);
        fill(frame, self.player_x, PADDLE_Y, PADDLE_W, PADDLE_H, PADDLE_SHADE);
        let w = if self.game == ToyGame::Shoot { OBJ + 2 } else { OBJ };
        for &(x, y) in &self.objects {
            fill(frame, x, y, w, OBJ, OBJECT_SHADE);
        }
        if let Some((x, y)) = self.bullet {
            fill(frame, x, y, 2, 4, BULLET_SHADE);
        }
    }
}

fn fill(frame: &mut [u8], x: i32, y: i32, w: i32, h: i32, shade: u8) {
    let (x0, x1) = (x.max(0) as usize, (x + w).min(SIDE) as usize);
    for row in y.max(0)..(y + h).min(SIDE) {
        let r = row as usize * FRAME_SIDE;
        frame[r + x0..r + x1].fill(shade);
    }
}

/// `n` toy games stepped in lock-step, with ALE's frame stacking and autoreset semantics.
pub struct ToyVecEnv {
    spec: GameSpec,
    game: ToyGame,
    config: EnvConfig,
    states: Vec<ToyState>,
    rng: Pcg32,
    prev_action: Vec<u32>,
    pending: Vec<u32>,
    b: StepBuffers,
}

impl ToyVecEnv {
    pub fn new(game: ToyGame, spec: GameSpec, config: &EnvConfig) -> Self {
        let n = config.num_envs;
        Self {
            spec,
            game,
            config: config.clone(),
            states: (0..n).map(|i| ToyState::new(game, i as u64)).collect(),
            rng: Pcg32::seed_from_u64(0),
            prev_action: vec![0; n],
            pending: vec![0; n],
            b: StepBuffers::new(n),
        }
    }

    /// Clears env `i`'s stack and draws its first frame (earlier stack slots are zero, as in ALE).
    fn start_episode(&mut self, i: usize) {
        let obs = &mut self.b.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES];
        obs.fill(0);
        self.states[i].render(&mut obs[(STACK - 1) * FRAME_PIXELS..]);
    }
}

impl VecEnv for ToyVecEnv {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.states.len()
    }

    fn rgb_frame(&self, i: usize) -> crate::Result<(usize, usize, Vec<u8>)> {
        // The newest stacked frame, 2x larger, gray.
        let f = &self.b.obs[i * OBS_BYTES + (STACK - 1) * FRAME_PIXELS..(i + 1) * OBS_BYTES];
        let side = FRAME_SIDE * 2;
        let mut rgb = vec![0u8; side * side * 3];
        for y in 0..side {
            for x in 0..side {
                let p = f[(y / 2) * FRAME_SIDE + x / 2];
                rgb[(y * side + x) * 3..(y * side + x) * 3 + 3].fill(p);
            }
        }
        Ok((side, side, rgb))
    }

    fn reset(&mut self, seed: u64) -> crate::Result<&[u8]> {
        self.rng = Pcg32::seed_from_u64(seed ^ 0x005e_ed0f_70e5);
        for i in 0..self.states.len() {
            self.states[i] = ToyState::new(
                self.game,
                seed.wrapping_add(i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            self.start_episode(i);
            self.prev_action[i] = 0;
        }
        Ok(self.b.restarted())
    }

    fn send(&mut self, actions: &[u32]) -> crate::Result<()> {
        // recv clamps each action into the game's set.
        super::check_actions(actions, self.states.len(), &self.spec)?;
        self.pending.copy_from_slice(actions);
        Ok(())
    }

    fn recv(&mut self) -> crate::Result<StepView<'_>> {
        self.b.finished.clear();
        let frame_skip = self.config.frame_skip.max(1) as u64;
        for i in 0..self.states.len() {
            self.b.rewards[i] = 0.0;
            self.b.terminated[i] = false;
            self.b.truncated[i] = false;
            self.b.life_lost[i] = false;
            self.b.reset_flags[i] = false;
            if self.b.needs_reset[i] {
                self.b.needs_reset[i] = false;
                self.states[i].reset();
                self.start_episode(i);
                self.b.reset_flags[i] = true;
                self.prev_action[i] = 0;
                continue;
            }
            let mut action = self.pending[i].min(SHOOTER_LAYOUT.len() as u32 - 1);
            let p = self.config.repeat_action_probability;
            if p > 0.0 && self.rng.random::<f32>() < p {
                action = self.prev_action[i];
            }
            self.prev_action[i] = action;
            let out = self.states[i].step(action);
            self.b.counters.add(i, out.reward);
            let frames = self.b.counters.steps[i] * frame_skip;
            let truncated = !out.terminated && frames >= self.config.max_episode_frames as u64;
            self.b.rewards[i] = out.reward;
            self.b.terminated[i] = out.terminated;
            self.b.truncated[i] = truncated;
            self.b.life_lost[i] = out.life_lost;
            let obs = &mut self.b.obs[i * OBS_BYTES..(i + 1) * OBS_BYTES];
            obs.copy_within(FRAME_PIXELS.., 0);
            self.states[i].render(&mut obs[(STACK - 1) * FRAME_PIXELS..]);
            if out.terminated || truncated {
                self.b.needs_reset[i] = true;
                self.b.finished.push(self.b.counters.finish(i, frames, truncated));
            }
        }
        Ok(self.b.view())
    }
}
