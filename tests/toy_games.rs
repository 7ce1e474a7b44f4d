//! Toy games: deterministic under a seed, frames show what the game holds, rewards follow the
//! rules, and a good policy beats a random one clearly.

use rand::{Rng, SeedableRng};
use uga::env::toy::{ToyGame, ToyState};
use uga::env::{self, EnvConfig, FRAME_PIXELS, FRAME_SIDE, OBS_BYTES, STACK};

fn config(n: usize) -> EnvConfig {
    EnvConfig { num_envs: n, repeat_action_probability: 0.0, ..Default::default() }
}

/// Columns of the paddle (shade 200) and of the brightest object (255) in a frame.
fn paddle_and_object(frame: &[u8]) -> (f32, Option<f32>) {
    let mut paddle = Vec::new();
    let mut object = Vec::new();
    for (i, &p) in frame.iter().enumerate() {
        let x = (i % FRAME_SIDE) as f32;
        if p == 200 {
            paddle.push(x);
        } else if p == 255 {
            object.push((i / FRAME_SIDE, x));
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    // The lowest object is the one that matters.
    let lowest = object.iter().map(|o| o.0).max();
    let xs: Vec<f32> = object.iter().filter(|o| Some(o.0) == lowest).map(|o| o.1).collect();
    (mean(&paddle), (!xs.is_empty()).then(|| mean(&xs)))
}

/// Plays one episode per env with `policy(frame) -> action`, returns raw returns.
fn play(game: ToyGame, episodes: usize, mut policy: impl FnMut(&[u8]) -> u32) -> Vec<f64> {
    let mut e = env::make(&game.spec(), &config(episodes)).unwrap();
    let mut obs = e.reset(7).unwrap().to_vec();
    let mut done = vec![None; episodes];
    while done.iter().any(|d| d.is_none()) {
        let actions: Vec<u32> =
            (0..episodes).map(|i| policy(&obs[i * OBS_BYTES..(i + 1) * OBS_BYTES])).collect();
        let s = e.step(&actions).unwrap();
        for f in s.finished {
            done[f.env].get_or_insert(f.raw_return);
        }
        obs.copy_from_slice(s.obs);
    }
    done.into_iter().map(|d| d.unwrap()).collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

#[test]
fn same_seed_same_game() {
    for game in ToyGame::ALL {
        let run = |seed| {
            let mut e = env::make(&game.spec(), &config(4)).unwrap();
            let mut frames = e.reset(seed).unwrap().to_vec();
            let mut rng = rand_pcg::Pcg32::seed_from_u64(3);
            for _ in 0..300 {
                let a: Vec<u32> = (0..4).map(|_| rng.random_range(0..6)).collect();
                let s = e.step(&a).unwrap();
                frames.extend_from_slice(s.obs);
                frames.extend(s.rewards.iter().map(|r| *r as i8 as u8));
            }
            frames
        };
        assert_eq!(run(5), run(5), "{game:?} is not deterministic");
        assert_ne!(run(5), run(6), "{game:?} ignores its seed");
    }
}

#[test]
fn frames_show_the_paddle_and_the_objects() {
    let mut s = ToyState::new(ToyGame::Catch, 1);
    let mut f = vec![0u8; FRAME_PIXELS];
    s.render(&mut f);
    let (paddle, object) = paddle_and_object(&f);
    assert!((paddle - 41.5).abs() < 1.0, "paddle starts centred, at {paddle}");
    assert!(object.is_some(), "a falling object is drawn");
    // RIGHT moves the paddle right by 4 pixels.
    s.step(2);
    s.render(&mut f);
    assert!((paddle_and_object(&f).0 - paddle - 4.0).abs() < 1e-3);
    assert!(f.iter().filter(|&&p| p == 200).count() == 14 * 4, "paddle is 14x4");
}

#[test]
fn the_first_observation_of_an_episode_has_zeros_before_its_frame() {
    let mut e = env::make(&ToyGame::Dodge.spec(), &config(2)).unwrap();
    let obs = e.reset(0).unwrap();
    assert_eq!(obs.len(), 2 * OBS_BYTES);
    assert!(obs[..(STACK - 1) * FRAME_PIXELS].iter().all(|&p| p == 0));
    assert!(obs[(STACK - 1) * FRAME_PIXELS..OBS_BYTES].iter().any(|&p| p != 0));
}

#[test]
fn catch_rewards_a_catch_and_punishes_a_miss() {
    // Staying still catches only objects that fall onto the paddle.
    let mut s = ToyState::new(ToyGame::Catch, 11);
    let mut rewards = Vec::new();
    loop {
        let out = s.step(0);
        if out.reward != 0.0 {
            rewards.push(out.reward);
        }
        if out.terminated {
            break;
        }
    }
    assert_eq!(rewards.len(), 10, "ten objects per episode");
    assert!(rewards.iter().all(|&r| r == 1.0 || r == -1.0));
    assert!(rewards.contains(&-1.0));
}

#[test]
fn a_good_policy_beats_random_play_in_every_game() {
    let episodes = 16;
    for game in ToyGame::ALL {
        let mut rng = rand_pcg::Pcg32::seed_from_u64(9);
        let random = mean(&play(game, episodes, |_| rng.random_range(0..6)));
        let good = mean(&play(game, episodes, |obs| {
            let frame = &obs[(STACK - 1) * FRAME_PIXELS..];
            let (paddle, object) = paddle_and_object(frame);
            let Some(x) = object else { return 0 };
            let centre = paddle;
            match game {
                ToyGame::Catch => {
                    if x > centre + 2.0 {
                        2
                    } else if x < centre - 2.0 {
                        3
                    } else {
                        0
                    }
                }
                ToyGame::Shoot => {
                    // Lead the moving target by the bullet's ~10-step flight.
                    let v = paddle_and_object(
                        &obs[(STACK - 2) * FRAME_PIXELS..(STACK - 1) * FRAME_PIXELS],
                    )
                    .1
                    .map_or(0.0, |p| x - p);
                    let aim = (x + 10.0 * v).clamp(4.0, 80.0);
                    if (aim - centre).abs() < 3.0 {
                        1
                    } else if aim > centre {
                        2
                    } else {
                        3
                    }
                }
                ToyGame::Dodge => {
                    // Move away from the lowest rock when it is above the paddle.
                    if (x - centre).abs() > 12.0 {
                        0
                    } else if x > centre || centre > 70.0 {
                        3
                    } else {
                        2
                    }
                }
            }
        }));
        assert!(good > random + 2.0, "{game:?}: good policy {good:.2} vs random {random:.2}");
    }
}
