//! The study's tables, computed from its runs: scratch baselines, transfers against scratch,
//! zero-shot scores, costs.

use std::fmt::Write;
use std::path::Path;

use serde::Serialize;

use super::{Arm, Run};
use crate::Result;
use crate::curriculum::{Plan, Source};
use crate::evaluation::stats::{Aggregate, interval, moving_average};
use crate::reporting::{across_seeds, against_scratch, plot};

/// Bootstrap resamples of every interval (as the seed groups' reports draw them).
const REPS: usize = 10_000;

/// A mean over seeds with its 95% stratified-bootstrap interval.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Estimate {
    pub mean: f64,
    pub low: f64,
    pub high: f64,
    /// Seeds it is over.
    pub n: usize,
}

impl Estimate {
    /// None for no values; one value is its own "interval".
    fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let table: Vec<Vec<f64>> = values.iter().map(|v| vec![*v]).collect();
        let i = interval(&table, Aggregate::Mean, REPS, 0.95, 0);
        Some(Self { mean: i.point, low: i.low, high: i.high, n: values.len() })
    }

    fn text(e: Option<Self>, digits: usize) -> String {
        match e {
            None => "-".into(),
            Some(e) => format!("{:.digits$} [{:.digits$}, {:.digits$}]", e.mean, e.low, e.high),
        }
    }
}

#[derive(Debug, Serialize)]
pub(crate) struct ScratchRow {
    pub arm: String,
    pub stage: String,
    pub game: String,
    pub budget: String,
    /// Greedy (the run's eval epsilon) score when the stage ended.
    pub final_score: Option<Estimate>,
    pub random: Option<f64>,
    pub human_normalized: Option<Estimate>,
    /// The training return's moving average at the stage's episode [`PAPER_EPISODE`].
    pub train_return_ep100: Option<Estimate>,
}

/// The episode the paper's tables first report a training return at (the moving average of
/// its last 100 episodes), and the one the study's tables report too, beside it.
const PAPER_EPISODE: usize = 100;

/// The moving average (100) of a stage's training returns at its episode `episode`; None if
/// the stage ended before it.
fn return_at_episode(c: &crate::reporting::Curve, episode: usize) -> Option<f64> {
    moving_average(&c.returns, 100).get(episode.checked_sub(1)?).copied()
}

/// [`return_at_episode`] at [`PAPER_EPISODE`] of `stage`'s `label` curve in every run that has it.
fn returns_at_paper_episode(arm: &Arm, stage: &str, label: &str) -> Option<Estimate> {
    let values: Vec<f64> = arm
        .runs
        .iter()
        .filter_map(|r| curve_of(r, stage, label))
        .filter_map(|c| return_at_episode(c, PAPER_EPISODE))
        .collect();
    Estimate::of(&values)
}

/// `run`'s training curve of `label` in `stage`.
fn curve_of<'r>(run: &'r Run, stage: &str, label: &str) -> Option<&'r crate::reporting::Curve> {
    run.curves.iter().find(|c| c.stage == stage && c.game == label)
}

#[derive(Debug, Serialize)]
pub(crate) struct TransferRow {
    pub arm: String,
    pub stage: String,
    pub game: String,
    pub source: String,
    pub init: String,
    pub baseline: String,
    pub jumpstart: Option<Estimate>,
    pub area_ratio: Option<Estimate>,
    /// Over the seeds where both curves reached scratch's final moving average.
    pub speedup: Option<Estimate>,
    pub final_transfer: Option<Estimate>,
    pub final_scratch: Option<Estimate>,
    /// Transfer minus scratch, seed by seed.
    pub final_gain: Option<Estimate>,
    /// Seeds whose two stages both ended with a training curve: what the curve metrics are
    /// over.
    pub curve_seeds: usize,
    /// The transfer stage's training return's moving average at its episode [`PAPER_EPISODE`].
    pub train_return_ep100: Option<Estimate>,
    /// What the source cost: the budgets and mean wall-clock seconds of the source stage and of
    /// every stage it loaded from in turn.
    pub pretraining: String,
    pub pretraining_s: f64,
    pub figure: String,
}

/// Two transfer stages of one game in the same runs that differ in one thing: where their
/// weights come from ([`Differs::Source`]: a curriculum's encoder against one game's) or how
/// they load them ([`Differs::Loading`]: the whole agent going on against its encoder under a
/// fresh head).
#[derive(Debug, Serialize)]
pub(crate) struct PairRow {
    pub arm: String,
    pub game: String,
    pub stage: String,
    pub source: String,
    /// What it loads and freezes: `encoder load+freeze, head fresh`.
    pub init: String,
    pub against: String,
    pub against_source: String,
    pub against_init: String,
    /// The stage's total reward over the other's, over their common episodes, seed by seed.
    pub area_ratio: Option<Estimate>,
    /// The stage's final score minus the other's, seed by seed.
    pub difference: Option<Estimate>,
    /// Seeds on which the stage ends ahead.
    pub ahead: usize,
}

/// What the two stages of a [`PairRow`] differ in (the other is the same).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Differs {
    Source,
    Loading,
}

#[derive(Debug, Serialize)]
pub(crate) struct ZeroShotRow {
    pub arm: String,
    pub game: String,
    pub episodes: usize,
    pub score: Option<Estimate>,
    pub random: Option<f64>,
    /// A scratch stage of the same game elsewhere in the study, and its final score.
    pub scratch: Option<(String, Estimate)>,
}

#[derive(Debug, Serialize)]
pub(crate) struct CostRow {
    pub arm: String,
    pub runs: usize,
    pub missing: usize,
    pub agent_steps: Option<Estimate>,
    pub wall_s: Option<Estimate>,
}

#[derive(Debug, Serialize)]
pub(crate) struct Results {
    pub scratch: Vec<ScratchRow>,
    pub transfer: Vec<TransferRow>,
    pub source_pairs: Vec<PairRow>,
    pub loading_pairs: Vec<PairRow>,
    pub zero_shot: Vec<ZeroShotRow>,
    pub cost: Vec<CostRow>,
}

impl Results {
    /// Every table; the transfer figures go to `out`.
    pub fn compute(arms: &[Arm], out: &Path) -> Result<Self> {
        let mut transfer = Vec::new();
        for arm in arms {
            transfer.extend(transfer_rows(arm, out)?);
        }
        Ok(Self {
            scratch: arms.iter().flat_map(scratch_rows).collect(),
            transfer,
            source_pairs: arms.iter().flat_map(|a| pair_rows(a, Differs::Source)).collect(),
            loading_pairs: arms.iter().flat_map(|a| pair_rows(a, Differs::Loading)).collect(),
            zero_shot: arms.iter().flat_map(|a| zero_shot_rows(a, arms)).collect(),
            cost: arms.iter().map(cost_row).collect(),
        })
    }

    /// The tables as markdown, headed by what they are over.
    pub fn markdown(&self, dir: &Path) -> String {
        let mut md = format!(
            "# Results of the study in {}\n\nEvery figure: the mean over seeds [95% stratified-bootstrap interval, 10,000 resamples] (n = seeds). Scores are greedy evaluations (the runs' `eval_epsilon`) when a stage ended, episodes cut at `eval_max_frames`.\n",
            dir.display()
        );
        scratch_markdown(&mut md, &self.scratch);
        transfer_markdown(&mut md, &self.transfer);
        pairs_markdown(&mut md, &self.source_pairs, Differs::Source);
        pairs_markdown(&mut md, &self.loading_pairs, Differs::Loading);
        zero_shot_markdown(&mut md, &self.zero_shot);
        cost_markdown(&mut md, &self.cost);
        md
    }
}

fn scratch_markdown(md: &mut String, rows: &[ScratchRow]) {
    md.push_str(SCRATCH_HEAD);
    for r in rows {
        let _ = writeln!(
            md,
            "| {} / {} | {} | {} | {} | {} | {} | {} | {} |",
            r.arm,
            r.stage,
            r.game,
            r.budget,
            Estimate::text(r.final_score, 1),
            r.random.map_or("-".into(), |v| format!("{v:.1}")),
            Estimate::text(r.human_normalized, 3),
            Estimate::text(r.train_return_ep100, 1),
            r.final_score.map_or(0, |e| e.n)
        );
    }
}

fn transfer_markdown(md: &mut String, rows: &[TransferRow]) {
    md.push_str(TRANSFER_HEAD);
    for r in rows {
        let _ = writeln!(
            md,
            "| {} / {} | {} | {}: {} | {} | {} | {} | {} | {} | {} | {} | {} | {} ({:.0} s) | {} |",
            r.arm,
            r.stage,
            r.game,
            r.source,
            r.init,
            r.baseline,
            Estimate::text(r.jumpstart, 1),
            Estimate::text(r.area_ratio, 2),
            speedup_text(r),
            Estimate::text(r.final_transfer, 1),
            Estimate::text(r.final_scratch, 1),
            Estimate::text(r.final_gain, 1),
            Estimate::text(r.train_return_ep100, 1),
            r.pretraining,
            r.pretraining_s,
            r.final_gain.map_or(0, |e| e.n)
        );
    }
}

fn zero_shot_markdown(md: &mut String, rows: &[ZeroShotRow]) {
    md.push_str("\n## Zero-shot\n\n| sweep | game | episodes a seed | zero-shot score | random play | scratch at the study's steps |\n|---|---|---|---|---|---|\n");
    for r in rows {
        let scratch = r
            .scratch
            .as_ref()
            .map_or("-".into(), |(what, e)| format!("{} ({what})", Estimate::text(Some(*e), 1)));
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {scratch} |",
            r.arm,
            r.game,
            r.episodes,
            Estimate::text(r.score, 1),
            r.random.map_or("-".into(), |v| format!("{v:.1}"))
        );
    }
}

fn cost_markdown(md: &mut String, rows: &[CostRow]) {
    md.push_str("\n## Cost\n\n| sweep | runs | not read | agent steps a run | wall-clock a run, s |\n|---|---|---|---|---|\n");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            r.arm,
            r.runs,
            r.missing,
            Estimate::text(r.agent_steps, 0),
            Estimate::text(r.wall_s, 0)
        );
    }
}

const SCRATCH_HEAD: &str = "\n## Scratch baselines\n\nTraining return at episode 100: the moving average of the stage's last 100 training episodes' raw returns at its 100th (epsilon-greedy as it trained), the measure of the paper's tables; - where a stage ended before it.\n\n| sweep / stage | game | budget | final score | random play | human-normalized | training return at episode 100 | n |\n|---|---|---|---|---|---|---|---|\n";

const TRANSFER_HEAD: &str = "\n## Transfer against scratch at equal steps\n\nEach transfer stage against the scratch stage of its game in the same run (same seed, same budget), on their training curves as `uga report` computes them (Taylor and Stone 2009): jumpstart over the first quarter of their common number of episodes (at most 100 episodes), total-reward ratio, transfer's area over scratch's over those common episodes; time-to-threshold speed-up, episodes scratch needs to reach its own final moving average over those transfer needs, each on its whole curve, once a full window's average reaches it (over the seeds where both reach it). Final scores are greedy evaluations when each stage ended; the gain is transfer minus scratch, seed by seed. Training return at episode 100: the transfer stage's, as in the scratch table. Pretraining: what the source stage cost with the stages it was itself trained from (their budgets, each a stage's, and mean wall-clock), which a transfer costs on top of its own.\n\n| sweep / stage | game | from | baseline | jumpstart | total-reward ratio | time-to-threshold speed-up | final score | scratch's final score | final gain | training return at episode 100 | pretraining | n |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";

const SOURCE_PAIRS_HEAD: &str = "\n## One source against another\n\nTwo transfer stages of one game that load alike (the same encoder and head settings) from different sources, in the same runs: the first's total reward over the second's over their common episodes (the total-reward ratio), and its final score minus the second's, seed by seed, and on how many seeds the first ends ahead.\n";

const LOADING_PAIRS_HEAD: &str = "\n## One loading against another\n\nTwo transfer stages of one game that load from the same source in different ways (what each loads and freezes of the encoder and the head), in the same runs: the first's total reward over the second's over their common episodes, and its final score minus the second's, seed by seed, and on how many seeds the first ends ahead.\n";

const PAIRS_TABLE: &str = "\n| sweep | game | stage | from | loads | against | from | loads | total-reward ratio | final-score difference | seeds ahead | n |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";

/// A pairs table under its heading, or a line saying there are none.
fn pairs_markdown(md: &mut String, rows: &[PairRow], differs: Differs) {
    let (head, none) = match differs {
        Differs::Source => (SOURCE_PAIRS_HEAD, "load alike from different sources"),
        Differs::Loading => (LOADING_PAIRS_HEAD, "load one source in different ways"),
    };
    md.push_str(head);
    if rows.is_empty() {
        let _ = writeln!(md, "\nNo two transfer stages of one game {none} here.");
        return;
    }
    md.push_str(PAIRS_TABLE);
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.arm,
            r.game,
            r.stage,
            r.source,
            r.init,
            r.against,
            r.against_source,
            r.against_init,
            Estimate::text(r.area_ratio, 2),
            Estimate::text(r.difference, 1),
            r.ahead,
            r.difference.map_or(0, |e| e.n)
        );
    }
}

fn speedup_text(r: &TransferRow) -> String {
    let n = r.curve_seeds;
    match r.speedup {
        None if n == 0 => "-".into(),
        None => "never both reached".into(),
        Some(e) => format!("{}x ({} of {n} seeds)", Estimate::text(Some(e), 2), e.n),
    }
}

/// The score of `label` when stage `stage` ended (its stage-end evaluation row), if evaluated.
fn stage_end_score(run: &Run, stage: usize, label: &str) -> Option<f64> {
    let col = run.matrix.games.iter().position(|g| g == label)?;
    let row = run.matrix.rows.iter().find(|r| r.stage_end && r.stage_index == stage)?;
    row.cells[col].as_ref().map(|c| c.mean)
}

/// A stage's game labels (the name, with the stage's mode and difficulty).
fn labels(run: &Run, stage: usize) -> Vec<(String, String)> {
    let st = &run.plan.stages[stage];
    st.games.iter().map(|g| (st.env.label(&g.name), g.id.clone())).collect()
}

fn is_scratch(run: &Run, stage: usize) -> bool {
    run.plan.stages[stage].is_scratch()
}

/// The first stage of `run` that trains `label` from scratch: the baseline a transfer or a
/// zero-shot score is held against.
fn first_scratch_of(run: &Run, label: &str) -> Option<usize> {
    (0..run.plan.stages.len())
        .find(|&j| is_scratch(run, j) && labels(run, j).iter().any(|(l, _)| l == label))
}

/// Seconds from the last record before the stage to its last record (training and
/// evaluations; a resumed run's clock restarts, so this is a lower bound there).
fn stage_seconds(run: &Run, stage: &str) -> f64 {
    let Some(first) = run.records.iter().position(|r| r.stage == stage) else { return 0.0 };
    let start = first.checked_sub(1).map_or(0.0, |i| run.records[i].wall_s);
    let end = run.records.iter().filter(|r| r.stage == stage).map(|r| r.wall_s).fold(0.0, f64::max);
    (end - start).max(0.0)
}

fn scratch_rows(arm: &Arm) -> Vec<ScratchRow> {
    let Some(first) = arm.runs.first() else { return Vec::new() };
    let mut rows = Vec::new();
    for (i, st) in first.plan.stages.iter().enumerate() {
        if !is_scratch(first, i) {
            continue;
        }
        for (label, id) in labels(first, i) {
            let finals: Vec<f64> =
                arm.runs.iter().filter_map(|r| stage_end_score(r, i, &label)).collect();
            let normalized: Vec<f64> = finals
                .iter()
                .filter_map(|s| crate::evaluation::human_normalized(&id, *s))
                .collect();
            let train_return_ep100 = returns_at_paper_episode(arm, &st.name, &label);
            rows.push(ScratchRow {
                arm: arm.name.clone(),
                stage: st.name.clone(),
                game: label,
                budget: st.budget_text(),
                final_score: Estimate::of(&finals),
                random: crate::evaluation::random_play(&id),
                human_normalized: Estimate::of(&normalized),
                train_return_ep100,
            });
        }
    }
    rows
}

fn transfer_rows(arm: &Arm, out: &Path) -> Result<Vec<TransferRow>> {
    let Some(first) = arm.runs.first() else { return Ok(Vec::new()) };
    let mut rows = Vec::new();
    for (i, st) in first.plan.stages.iter().enumerate() {
        if is_scratch(first, i) {
            continue;
        }
        for (label, _) in labels(first, i) {
            let Some(j) = first_scratch_of(first, &label) else { continue };
            let scratch_stage = &first.plan.stages[j].name;
            rows.push(transfer_row(arm, (i, &st.name), (j, scratch_stage), &label, out)?);
        }
    }
    Ok(rows)
}

/// One transfer stage against its scratch stage, seed by seed, with its figure.
fn transfer_row(
    arm: &Arm,
    (i, stage): (usize, &String),
    (j, scratch): (usize, &String),
    label: &str,
    out: &Path,
) -> Result<TransferRow> {
    let (mut jump, mut area, mut speed, mut fin, mut fin_s, mut gain) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut pairs = Vec::new();
    for run in &arm.runs {
        let (a, b) = (stage_end_score(run, i, label), stage_end_score(run, j, label));
        fin.extend(a);
        fin_s.extend(b);
        let (Some(a), Some(b)) = (a, b) else { continue };
        gain.push(a - b);
        // Curves only of stages that ended: a stage still training is no curve yet.
        if let (Some(t), Some(s)) = (curve_of(run, stage, label), curve_of(run, scratch, label)) {
            let m = against_scratch(t, s);
            jump.push(m.jumpstart);
            area.push(m.total_reward_ratio);
            speed.extend(m.time_to_threshold_speedup);
            pairs.push((t, s));
        }
    }
    let plan = &arm.runs[0].plan;
    let chain = source_chain(plan, i);
    let secs: Vec<f64> = arm
        .runs
        .iter()
        .map(|r| chain.iter().map(|&k| stage_seconds(r, &plan.stages[k].name)).sum())
        .collect();
    let pretraining_s = secs.iter().sum::<f64>() / secs.len().max(1) as f64;
    let figure = transfer_figure(arm, stage, scratch, label, &pairs, out)?;
    Ok(TransferRow {
        arm: arm.name.clone(),
        stage: stage.clone(),
        game: label.to_string(),
        source: plan.source_text(i),
        init: plan.stages[i].init_text(),
        baseline: scratch.clone(),
        jumpstart: Estimate::of(&jump),
        area_ratio: Estimate::of(&area),
        speedup: Estimate::of(&speed),
        final_transfer: Estimate::of(&fin),
        final_scratch: Estimate::of(&fin_s),
        final_gain: Estimate::of(&gain),
        curve_seeds: pairs.len(),
        train_return_ep100: returns_at_paper_episode(arm, stage, label),
        pretraining: pretraining_text(plan, &chain),
        pretraining_s,
        figure,
    })
}

/// Every pair of transfer stages of one game that differ in `differs` alone.
fn pair_rows(arm: &Arm, differs: Differs) -> Vec<PairRow> {
    let Some(first) = arm.runs.first() else { return Vec::new() };
    let plan = &first.plan;
    let transfers: Vec<(usize, String)> = (0..plan.stages.len())
        .filter(|&i| !is_scratch(first, i))
        .flat_map(|i| labels(first, i).into_iter().map(move |(label, _)| (i, label)))
        .collect();
    let mut rows = Vec::new();
    for (k, (i, label)) in transfers.iter().enumerate() {
        for (j, other) in &transfers[k + 1..] {
            let (a, b) = (&plan.stages[*i], &plan.stages[*j]);
            let same_init = a.init_text() == b.init_text();
            let same_source = plan.source_text(*i) == plan.source_text(*j);
            let wanted = match differs {
                Differs::Source => same_init && !same_source,
                Differs::Loading => same_source && !same_init,
            };
            if other == label && wanted {
                rows.push(pair_row(arm, (*i, &a.name), (*j, &b.name), label));
            }
        }
    }
    rows
}

/// Stage `i` against stage `j` on `label`, seed by seed.
fn pair_row(
    arm: &Arm,
    (i, stage): (usize, &str),
    (j, against): (usize, &str),
    label: &str,
) -> PairRow {
    let (mut diffs, mut area) = (Vec::new(), Vec::new());
    for run in &arm.runs {
        if let (Some(a), Some(b)) = (stage_end_score(run, i, label), stage_end_score(run, j, label))
        {
            diffs.push(a - b);
        }
        if let (Some(t), Some(o)) = (curve_of(run, stage, label), curve_of(run, against, label)) {
            area.push(against_scratch(t, o).total_reward_ratio);
        }
    }
    let plan = &arm.runs[0].plan;
    PairRow {
        arm: arm.name.clone(),
        game: label.to_string(),
        stage: stage.to_string(),
        source: plan.source_text(i),
        init: plan.stages[i].init_text(),
        against: against.to_string(),
        against_source: plan.source_text(j),
        against_init: plan.stages[j].init_text(),
        area_ratio: Estimate::of(&area),
        difference: Estimate::of(&diffs),
        ahead: diffs.iter().filter(|&&d| d > 0.0).count(),
    }
}

/// The stages stage `i`'s weights were trained in before it, first trained first: its source
/// stage, the stage that one loaded from, and so on back to one that began from scratch (or
/// from a file). A curriculum's last stage stands on all of it.
fn source_chain(plan: &Plan, i: usize) -> Vec<usize> {
    let mut chain = Vec::new();
    let mut at = &plan.stages[i].source;
    while let Source::Stage(k) = *at {
        chain.push(k);
        at = &plan.stages[k].source;
    }
    chain.reverse();
    chain
}

/// The chain's budgets: `60000 steps`, `3 stages of 60000 steps`, or each in turn joined by
/// `+`; `-` for a stage that stands on none.
fn pretraining_text(plan: &Plan, chain: &[usize]) -> String {
    let budgets: Vec<String> = chain.iter().map(|&k| plan.stages[k].budget_text()).collect();
    match budgets.as_slice() {
        [] => "-".into(),
        [one] => one.clone(),
        [first, rest @ ..] if rest.iter().all(|b| b == first) => {
            format!("{} stages of {first}", budgets.len())
        }
        _ => budgets.join(" + "),
    }
}

/// `ARM_STAGE.svg|png`: the transfer stage's and its scratch stage's training curves,
/// each the mean over seeds of their moving averages with a 95% bootstrap band.
fn transfer_figure(
    arm: &Arm,
    stage: &str,
    scratch: &str,
    label: &str,
    pairs: &[(&crate::reporting::Curve, &crate::reporting::Curve)],
    out: &Path,
) -> Result<String> {
    let shortest = pairs.iter().map(|(t, s)| t.returns.len().min(s.returns.len())).min();
    let window = (shortest.unwrap_or(0) / 4).clamp(1, 100);
    let scratch_returns: Vec<&[f64]> = pairs.iter().map(|(_, s)| s.returns.as_slice()).collect();
    let stage_returns: Vec<&[f64]> = pairs.iter().map(|(t, _)| t.returns.as_slice()).collect();
    let mut series = Vec::new();
    for (k, (name, returns)) in
        [(scratch, scratch_returns), (stage, stage_returns)].into_iter().enumerate()
    {
        let (mean, band) = across_seeds(&returns, window, 2_000);
        series.push(plot::Series {
            label: format!("{name} (mean of {} seeds)", returns.len()),
            values: mean,
            colour: plot::PALETTE[k].into(),
            faint: false,
            band: Some(band),
        });
    }
    let title = format!("{label}: {stage} against {scratch}, moving average ({window}), 95% band");
    let stem = format!("{}_{}", crate::fsutil::slug(&arm.name), crate::fsutil::slug(stage));
    let (svg, png) = plot::line_plot(&title, "episode", "raw return", &series);
    crate::fsutil::write_atomic(&out.join(format!("{stem}.svg")), svg.as_bytes())?;
    crate::fsutil::write_atomic(&out.join(format!("{stem}.png")), &png)?;
    Ok(format!("{stem}.png"))
}

fn zero_shot_rows(arm: &Arm, arms: &[Arm]) -> Vec<ZeroShotRow> {
    let Some(first) = arm.runs.first() else { return Vec::new() };
    let Some(eval) = &first.plan.evaluate else { return Vec::new() };
    let mut rows = Vec::new();
    for game in &eval.games {
        let label = eval.env.label(&game.name);
        let per_seed: Vec<f64> = arm
            .runs
            .iter()
            .filter_map(|r| r.zero_shot.iter().find(|z| z.game_id == game.id).map(|z| z.mean))
            .collect();
        rows.push(ZeroShotRow {
            arm: arm.name.clone(),
            game: label.clone(),
            episodes: eval.episodes,
            score: Estimate::of(&per_seed),
            random: crate::evaluation::random_play(&game.id),
            scratch: scratch_elsewhere(arms, &label),
        });
    }
    rows
}

/// The first scratch stage of `label` in the study and its final score over seeds.
fn scratch_elsewhere(arms: &[Arm], label: &str) -> Option<(String, Estimate)> {
    for arm in arms {
        let Some(first) = arm.runs.first() else { continue };
        let Some(i) = first_scratch_of(first, label) else { continue };
        let st = &first.plan.stages[i];
        let finals: Vec<f64> =
            arm.runs.iter().filter_map(|r| stage_end_score(r, i, label)).collect();
        let what = format!("{} / {}, {}", arm.name, st.name, st.budget_text());
        return Estimate::of(&finals).map(|e| (what, e));
    }
    None
}

fn cost_row(arm: &Arm) -> CostRow {
    let steps: Vec<f64> = arm
        .runs
        .iter()
        .filter_map(|r| r.records.iter().map(|x| x.agent_steps).max().map(|s| s as f64))
        .collect();
    let wall: Vec<f64> =
        arm.runs.iter().map(|r| r.records.iter().map(|x| x.wall_s).fold(0.0, f64::max)).collect();
    CostRow {
        arm: arm.name.clone(),
        runs: arm.runs.len(),
        missing: arm.missing,
        agent_steps: Estimate::of(&steps),
        wall_s: Estimate::of(&wall),
    }
}

#[cfg(test)]
mod tests {
    use super::{pretraining_text, return_at_episode, source_chain};
    use crate::reporting::Curve;

    #[test]
    fn pretraining_counts_every_stage_the_source_stood_on() {
        let path = std::path::Path::new("curricula/minatar_held_out.toml");
        let plan = crate::curriculum::load(path, 1.0).unwrap();
        let stage = |name: &str| plan.stages.iter().position(|s| s.name == name).unwrap();
        let pretraining = |name: &str| pretraining_text(&plan, &source_chain(&plan, stage(name)));
        // Freeway continued from Asterix, which continued from Breakout.
        let chain = source_chain(&plan, stage("space_invaders_curriculum_frozen"));
        assert_eq!(chain, [stage("breakout"), stage("asterix"), stage("freeway")]);
        assert_eq!(pretraining("space_invaders_curriculum_frozen"), "3 stages of 60000 steps");
        assert_eq!(pretraining("space_invaders_breakout_frozen"), "60000 steps");
        assert_eq!(pretraining("space_invaders_scratch"), "-");
    }

    fn curve(returns: Vec<f64>) -> Curve {
        Curve {
            run: "r".into(),
            stage: "s".into(),
            game: "g".into(),
            name: "g".into(),
            scratch: true,
            lengths: vec![1.0; returns.len()],
            losses: vec![0.0; returns.len()],
            returns,
        }
    }

    #[test]
    fn the_return_at_an_episode_is_the_moving_average_of_the_100_before_it() {
        // Episodes 1..=150 return 1, 2, ..., 150: at episode 100 the mean of 1..=100, at 150
        // the mean of 51..=150.
        let c = curve((1..=150).map(f64::from).collect());
        assert_eq!(return_at_episode(&c, 100), Some(50.5));
        assert_eq!(return_at_episode(&c, 150), Some(100.5));
        assert_eq!(return_at_episode(&c, 151), None, "the stage ended before it");
        assert_eq!(return_at_episode(&c, 0), None);
    }
}
