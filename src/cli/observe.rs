//! What training shows as it goes: progress bars and lines on a terminal ([`Terminal`]),
//! plain lines for a log file ([`LogLines`]), and an evaluation's result.

use std::path::Path;

use indicatif::{ProgressBar, ProgressStyle};
use uga::curriculum::StagePlan;
use uga::evaluation::EvalResult;
use uga::train::{LoopTime, Observer, Progress};

/// Progress bars and episode lines on the terminal.
pub struct Terminal {
    bar: Option<ProgressBar>,
    /// When this session's first progress came, and the run's fraction done then.
    run_start: Option<(std::time::Instant, f64)>,
    /// The stage's loop phases at its last progress, for its last line.
    loop_time: LoopTime,
}

impl Terminal {
    pub fn new() -> Self {
        Self { bar: None, run_start: None, loop_time: LoopTime::default() }
    }

    /// `run 34% eta 1h05m`: the whole curriculum's progress and the time left at this
    /// session's pace.
    fn run_eta(&mut self, done: Option<f64>) -> String {
        let Some(done) = done else { return String::new() };
        let (t0, f0) = *self.run_start.get_or_insert((std::time::Instant::now(), done));
        let elapsed = t0.elapsed().as_secs_f64();
        let rate = (done - f0) / elapsed.max(1e-9);
        if rate <= 0.0 || elapsed < 5.0 {
            return format!(" run {:.0}%", done * 100.0);
        }
        let left = ((1.0 - done) / rate) as u64;
        format!(" run {:.0}% eta {}h{:02}m", done * 100.0, left / 3600, left / 60 % 60)
    }
}

impl Observer for Terminal {
    fn stage_started(&mut self, index: usize, stage: &StagePlan) {
        self.loop_time = LoopTime::default();
        let bar = ProgressBar::new(1000);
        bar.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {percent:>3}% stage eta {eta} {msg}")
                .unwrap()
                .progress_chars("=> "),
        );
        let games: Vec<&str> = stage.games.iter().map(|g| g.name.as_str()).collect();
        bar.set_prefix(format!("stage {} {} ({})", index + 1, stage.name, games.join("+")));
        self.bar = Some(bar);
    }
    fn progress(&mut self, p: &Progress) {
        self.loop_time = p.loop_time;
        let run = self.run_eta(p.run_done);
        if let Some(bar) = &self.bar {
            bar.set_position((p.done * 1000.0) as u64);
            let ret = p.mean_return.map(|r| format!("{r:.1}")).unwrap_or("-".into());
            let loss = p.loss.map(|l| format!("{l:.4}")).unwrap_or("-".into());
            bar.set_message(format!(
                "frames {} ep {} {:.0} steps/s return(100) {ret} eps {:.3} loss {loss}{run}",
                p.frames, p.episodes, p.steps_per_s, p.epsilon
            ));
        }
    }
    fn stage_finished(&mut self, index: usize, checkpoint: &Path) {
        if let Some(bar) = self.bar.take() {
            bar.finish();
        }
        eprintln!("stage {} done: {}{}", index + 1, checkpoint.display(), phases(&self.loop_time));
    }
    fn evaluated(&mut self, r: &EvalResult) {
        print_eval(r);
    }
    fn notice(&mut self, message: &str) {
        eprintln!("{message}");
    }
}

pub fn print_eval(r: &EvalResult) {
    let hns = match (r.human_normalized, uga::evaluation::random_play(&r.game_id)) {
        (Some(h), _) => format!("human-normalized {h:.3}"),
        // MinAtar: random play measured here, no human score published.
        (None, Some(random)) => format!("random play {random:.2}, no human reference"),
        (None, None) => "no random/human reference for this game".into(),
    };
    let cut = r.truncated.iter().filter(|&&t| t).count();
    let cut = if cut > 0 {
        format!("; {cut} cut at the frame cap (their scores are lower bounds)")
    } else {
        String::new()
    };
    println!(
        "{}: mean raw score {:.1} ± {:.1} over {} episodes (epsilon {}), {hns}{cut}{}",
        r.game,
        r.mean,
        r.std,
        r.episodes,
        r.epsilon,
        actions_taken(&r.actions)
    );
}

/// "; actions UP 93%, NOOP 5%, DOWN 2%": the three most taken, so a policy stuck on one
/// action shows in the score's line.
fn actions_taken(actions: &[uga::evaluation::ActionCount]) -> String {
    let shares = uga::evaluation::action_shares(actions);
    if shares.is_empty() {
        return String::new();
    }
    let top: Vec<String> =
        shares.iter().take(3).map(|(a, s)| format!("{a} {:.0}%", s * 100.0)).collect();
    let more = match shares.len().saturating_sub(3) {
        0 => String::new(),
        n => format!(" and {n} more"),
    };
    format!("; actions {}{more}", top.join(", "))
}

/// " (its loop: learning 81%, acting 11%, environments 8%)": where a stage's time went, so
/// that a slow run says whether the learner or the games hold it up. Nothing for a stage that
/// ran no loop this session.
fn phases(t: &LoopTime) -> String {
    if t.act_s + t.env_s + t.learn_s <= 0.0 {
        return String::new();
    }
    let [act, env, learn] = t.shares().map(|s| s * 100.0);
    format!(" (its loop: learning {learn:.0}%, acting {act:.0}%, environments {env:.0}%)")
}

/// Lines for a log file, where a progress bar would be noise: each stage, each evaluation and
/// the progress every 30 seconds.
pub struct LogLines {
    last: std::time::Instant,
    /// As [`Terminal`]'s.
    loop_time: LoopTime,
}

impl LogLines {
    pub fn new() -> Self {
        Self { last: std::time::Instant::now(), loop_time: LoopTime::default() }
    }
}

impl Observer for LogLines {
    fn stage_started(&mut self, index: usize, stage: &StagePlan) {
        self.loop_time = LoopTime::default();
        let games: Vec<&str> = stage.games.iter().map(|g| g.name.as_str()).collect();
        eprintln!("stage {} {} ({})", index + 1, stage.name, games.join("+"));
    }
    fn progress(&mut self, p: &Progress) {
        self.loop_time = p.loop_time;
        if self.last.elapsed().as_secs() < 30 {
            return;
        }
        self.last = std::time::Instant::now();
        let ret = p.mean_return.map(|r| format!("{r:.1}")).unwrap_or("-".into());
        let run = p.run_done.map(|d| format!(" run {:.0}%", d * 100.0)).unwrap_or_default();
        eprintln!(
            "stage {} {:.0}% frames {} ep {} {:.0} steps/s return(100) {ret}{run}",
            p.stage + 1,
            p.done * 100.0,
            p.frames,
            p.episodes,
            p.steps_per_s
        );
    }
    fn stage_finished(&mut self, index: usize, checkpoint: &Path) {
        eprintln!("stage {} done: {}{}", index + 1, checkpoint.display(), phases(&self.loop_time));
    }
    fn evaluated(&mut self, r: &EvalResult) {
        print_eval(r);
    }
    fn notice(&mut self, message: &str) {
        eprintln!("{message}");
    }
}
