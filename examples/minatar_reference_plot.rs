//! Draws bench/minatar/reference.sh's curves (its `curves.csv`) with uga's figure code: per
//! game, each program's mean training return across seeds against frames, with a 95%
//! t-interval band.
//!
//! `cargo run --release --example minatar_reference_plot -- OUT` writes `OUT/<game>.png`/`.svg`.

use std::collections::BTreeMap;

use uga::reporting::plot::{PALETTE, XySeries, xy_plot};

/// Two-sided 95% t quantiles, by degrees of freedom (1..=10).
const T95: [f64; 10] = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228];

fn main() -> anyhow::Result<()> {
    let out = std::path::PathBuf::from(std::env::args().nth(1).expect("usage: OUT directory"));
    let text = std::fs::read_to_string(out.join("curves.csv"))?;
    // (game, program) -> frames -> returns over seeds.
    let mut curves: BTreeMap<(String, String), BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let [game, program, _seed, frames, ret] = f[..] else { anyhow::bail!("bad row {line}") };
        let ret: f64 = ret.parse()?;
        if ret.is_finite() {
            let key = (game.to_string(), program.to_string());
            curves.entry(key).or_default().entry(frames.parse()?).or_default().push(ret);
        }
    }
    let games: Vec<String> = curves.keys().map(|k| k.0.clone()).collect();
    for game in games.iter().collect::<std::collections::BTreeSet<_>>() {
        let series: Vec<XySeries> = curves
            .iter()
            .filter(|((g, _), _)| g == game)
            .enumerate()
            .map(|(i, ((_, program), bins))| {
                let (mut points, mut band) = (Vec::new(), Vec::new());
                for (&frames, v) in bins {
                    let n = v.len() as f64;
                    let mean = v.iter().sum::<f64>() / n;
                    let var =
                        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
                    let h = T95[(v.len().max(2) - 2).min(9)] * (var / n).sqrt();
                    points.push((frames as f64, mean));
                    band.push((mean - h, mean + h));
                }
                let label =
                    format!("{program} ({} seeds)", bins.values().map(Vec::len).max().unwrap_or(0));
                XySeries {
                    label,
                    points,
                    band: Some(band),
                    colour: PALETTE[i % PALETTE.len()].into(),
                }
            })
            .collect();
        let name = uga::env::spec::display_name(game);
        let title = format!("MinAtar/{name}: uga against MinAtar's own DQN");
        let (svg, png) =
            xy_plot(&title, ("frames", "training return (mean, 95% CI)"), &series, &[]);
        std::fs::write(out.join(format!("{game}.svg")), svg)?;
        std::fs::write(out.join(format!("{game}.png")), png)?;
        println!("{}", out.join(format!("{game}.png")).display());
    }
    Ok(())
}
