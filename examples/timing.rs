use std::time::Instant;
use uga::agent::{Agent, DqnConfig, GameHead, Preset, Replay};
use uga::env::{self, toy::ToyGame, EnvConfig, OBS_BYTES};
use uga::model::QNetworkConfig;

fn main() {
    let small = std::env::args().nth(1).is_some();
    let net = if small { QNetworkConfig::new().with_channels([32, 32, 32]).with_hidden(256) } else { QNetworkConfig::new() };
    let mut dqn = DqnConfig::preset(Preset::Nature);
    dqn.batch_size = 32;
    let device = uga::agent::device("flex").unwrap();
    let mut agent = Agent::new(net, dqn, &device, 0);
    let spec = ToyGame::Catch.spec();
    let head = GameHead::new(&spec, 18).unwrap();
    let mut e = env::make(&spec, &EnvConfig { num_envs: 16, ..Default::default() }).unwrap();
    let obs = e.reset(0).unwrap().to_vec();
    let mut r = Replay::new(10000, &vec![0; 16], false, 0.6, 0.99, 1);
    for i in 0..16 { r.push_start(i, &obs[i*OBS_BYTES..(i+1)*OBS_BYTES]); }
    let mut o = obs.clone();
    let t = Instant::now();
    for _ in 0..200 {
        let s = e.step(&vec![2; 16]).unwrap();
        o.copy_from_slice(s.obs);
        for i in 0..16 { r.push_step(i, &o[i*OBS_BYTES..(i+1)*OBS_BYTES], 3, 0.0, false); }
    }
    println!("env+push 200x16: {:?}", t.elapsed());
    let t = Instant::now();
    for _ in 0..10 { agent.act(&o, &head, 0.0); }
    println!("act16: {:?}", t.elapsed() / 10);
    let mut rng = rand::rng();
    let t = Instant::now();
    for _ in 0..10 { r.sample(32, 1.0, &mut rng).unwrap(); }
    println!("sample32: {:?}", t.elapsed() / 10);
    let b = r.sample(32, 1.0, &mut rng).unwrap();
    phases(&agent, &b);
    for k in 0..6 {
        let t = Instant::now();
        agent.update(b.clone(), &[head.clone()]);
        println!("update32 #{k}: {:?}", t.elapsed());
    }
}

#[allow(dead_code)]
pub fn phases(agent: &Agent, b: &uga::agent::Batch) {
    use burn::prelude::*;
    let dev = agent.device().clone();
    let n = b.len();
    for _ in 0..3 {
        let t = Instant::now();
        let x = Tensor::<4>::from_data(TensorData::new(b.states.clone(), [n, 4, 84, 84]), &dev);
        let t1 = Instant::now();
        let e = agent.target.encoder.conv1.forward(x.clone());
        let _ = e.clone().into_data();
        let t2 = Instant::now();
        let q = agent.target.forward(x);
        let _ = q.into_data();
        let t3 = Instant::now();
        println!("from_data {:?} conv1 {:?} full fwd {:?}", t1 - t, t2 - t1, t3 - t2);
    }
}
