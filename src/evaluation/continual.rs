//! What every stage did to every game: the evaluation matrix (rows: after a stage, or at an
//! agent step during one; columns: the curriculum's games, then the held-out ones) and the
//! continual-learning metrics read off it (docs/evaluation.md gives every formula and its
//! source).

use serde::Serialize;

use crate::curriculum::{EvalTarget, Plan};
use crate::run_dir::EpisodeRecord;

/// One game's evaluation at one point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    pub mean: f64,
    pub std: f64,
    pub episodes: usize,
    /// Human-normalized mean, where a random/human reference exists.
    pub human_normalized: Option<f64>,
}

/// The evaluations at one point of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The stage that had just trained (or was training).
    pub stage: String,
    /// Index of that stage in the plan.
    pub stage_index: usize,
    /// Whether the row is the stage's end (otherwise a periodic evaluation within it).
    pub stage_end: bool,
    pub agent_steps: u64,
    /// One entry per column; `None` where that game was not evaluated.
    pub cells: Vec<Option<Cell>>,
}

impl Row {
    /// `after stage 2 (JourneyEscape)` or `stage 2 at step 40000`.
    pub fn label(&self) -> String {
        if self.stage_end {
            format!("after {}. {}", self.stage_index + 1, self.stage)
        } else {
            format!("{}. {} at step {}", self.stage_index + 1, self.stage, self.agent_steps)
        }
    }
}

/// Rows in run order, columns in the plan's evaluation order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Matrix {
    pub games: Vec<String>,
    /// Game ids (for human normalization), one per column.
    pub game_ids: Vec<String>,
    pub rows: Vec<Row>,
}

impl Matrix {
    /// The matrix of a run from its episode log: every `eval` record, grouped by the point it
    /// was taken at. Columns are the plan's evaluation targets, or else the games evaluated.
    pub fn from_log(plan: &Plan, records: &[EpisodeRecord]) -> Self {
        let evals: Vec<&EpisodeRecord> = records.iter().filter(|r| r.kind == "eval").collect();
        let (mut games, mut game_ids): (Vec<String>, Vec<String>) =
            plan.eval_targets.iter().map(|t| (t.label.clone(), t.game.id.clone())).unzip();
        for r in &evals {
            if !games.contains(&r.game) {
                let id = plan
                    .stages
                    .iter()
                    .flat_map(|s| &s.games)
                    .find(|g| g.name == r.game)
                    .map(|g| g.id.clone())
                    .unwrap_or_default();
                games.push(r.game.clone());
                game_ids.push(id);
            }
        }
        let mut rows: Vec<Row> = Vec::new();
        let mut scores: Vec<Vec<Vec<f64>>> = Vec::new();
        for r in &evals {
            let same = rows.last().is_some_and(|last| {
                last.agent_steps == r.agent_steps
                    && last.stage == r.stage
                    && last.stage_end == r.stage_end
            });
            if !same {
                let stage_index = plan.stages.iter().position(|s| s.name == r.stage).unwrap_or(0);
                rows.push(Row {
                    stage: r.stage.clone(),
                    stage_index,
                    stage_end: r.stage_end,
                    agent_steps: r.agent_steps,
                    cells: vec![None; games.len()],
                });
                scores.push(vec![Vec::new(); games.len()]);
            }
            let col = games.iter().position(|g| *g == r.game).expect("every game has a column");
            scores.last_mut().expect("a row")[col].push(r.raw_return);
        }
        for (row, row_scores) in rows.iter_mut().zip(&scores) {
            for (col, s) in row_scores.iter().enumerate() {
                if s.is_empty() {
                    continue;
                }
                let (mean, std) = super::mean_std(s);
                let human_normalized = super::human_normalized(&game_ids[col], mean);
                row.cells[col] = Some(Cell { mean, std, episodes: s.len(), human_normalized });
            }
        }
        Self { games, game_ids, rows }
    }

    /// The rows taken at stage ends, in order.
    pub fn stage_ends(&self) -> impl Iterator<Item = &Row> {
        self.rows.iter().filter(|r| r.stage_end)
    }

    /// `eval_matrix.csv`: one line per row; per game its mean, std, episodes and
    /// human-normalized score (empty where there is none).
    pub fn to_csv(&self) -> String {
        let mut out = String::from("point,stage,stage_end,agent_steps");
        for g in &self.games {
            let g = g.replace(',', ";");
            out.push_str(&format!(",{g} mean,{g} std,{g} episodes,{g} human_normalized"));
        }
        out.push('\n');
        for r in &self.rows {
            out.push_str(&format!(
                "{},{},{},{}",
                r.label().replace(',', ";"),
                r.stage,
                r.stage_end,
                r.agent_steps
            ));
            for c in &r.cells {
                match c {
                    Some(c) => out.push_str(&format!(
                        ",{},{},{},{}",
                        c.mean,
                        c.std,
                        c.episodes,
                        c.human_normalized.map(|h| h.to_string()).unwrap_or_default()
                    )),
                    None => out.push_str(",,,,"),
                }
            }
            out.push('\n');
        }
        out
    }
}

/// The continual-learning figures of one game.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GameMetrics {
    pub game: String,
    /// Whether a stage trains it (false: held out).
    pub trained: bool,
    /// Stages that train it (indices).
    pub stages: Vec<usize>,
    /// Score at the end of the last stage that trains it.
    pub after_own_training: Option<f64>,
    /// Score at the end of the run.
    pub final_score: Option<f64>,
    /// Best stage-end score from its own training on, before the last row, minus the final
    /// score (CORA's forgetting); `None` when the game trains last.
    pub forgetting: Option<f64>,
    /// Forgetting divided by the normalizer (human-normalized where a reference exists,
    /// otherwise by the largest absolute return the run saw for the game, as CORA does).
    pub forgetting_normalized: Option<f64>,
    /// How `forgetting_normalized` was normalized: `human` or `max_abs_return`.
    pub normalized_by: &'static str,
    /// Score before its own first stage (the row of the stage before it): zero-shot forward
    /// transfer; `None` for the first stage's games.
    pub zero_shot_before_training: Option<f64>,
    /// The same, human-normalized: above 0 is better than random play.
    pub zero_shot_human_normalized: Option<f64>,
    pub final_human_normalized: Option<f64>,
}

/// The whole curriculum's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    pub games: Vec<GameMetrics>,
    /// Mean final human-normalized score over the games that have a reference.
    pub average_final_human_normalized: Option<f64>,
    /// Mean normalized forgetting over the trained games that have one.
    pub average_forgetting_normalized: Option<f64>,
    /// Stage-end rows the figures were read from.
    pub stage_end_rows: usize,
}

impl Metrics {
    /// Reads the figures off the matrix's stage-end rows; `targets` says which stages train
    /// which column (the plan's evaluation targets) and `records` give each game's largest
    /// absolute return.
    pub fn compute(plan: &Plan, matrix: &Matrix, records: &[EpisodeRecord]) -> Self {
        let ends: Vec<&Row> = matrix.stage_ends().collect();
        let games = matrix
            .games
            .iter()
            .enumerate()
            .map(|(col, game)| {
                let target = plan.eval_targets.iter().find(|t| t.label == *game);
                let stages = training_stages(plan, target, game);
                let max_abs = records
                    .iter()
                    .filter(|r| r.game == *game)
                    .fold(0.0f64, |m, r| m.max(r.raw_return.abs()));
                game_metrics(game, &matrix.game_ids[col], col, &ends, stages, max_abs)
            })
            .collect::<Vec<_>>();
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        Self {
            average_final_human_normalized: mean(
                games.iter().filter_map(|g| g.final_human_normalized).collect(),
            ),
            average_forgetting_normalized: mean(
                games
                    .iter()
                    .filter(|g| g.trained)
                    .filter_map(|g| g.forgetting_normalized)
                    .collect(),
            ),
            stage_end_rows: ends.len(),
            games,
        }
    }
}

/// Indices of the stages that train `game` (by its evaluation label, flavour included).
fn training_stages(plan: &Plan, target: Option<&EvalTarget>, game: &str) -> Vec<usize> {
    plan.stages
        .iter()
        .enumerate()
        .filter(|(_, s)| {
            s.games.iter().any(|g| match target {
                Some(_) => EvalTarget::new(g, &s.env, true).label == game,
                None => g.name == game,
            })
        })
        .map(|(i, _)| i)
        .collect()
}

/// One column's figures from the stage-end rows (`ends`, in run order).
pub fn game_metrics(
    game: &str,
    game_id: &str,
    col: usize,
    ends: &[&Row],
    stages: Vec<usize>,
    max_abs_return: f64,
) -> GameMetrics {
    let at = |row: &Row| row.cells[col].as_ref().map(|c| c.mean);
    let row_of = |stage: usize| ends.iter().find(|r| r.stage_index == stage).copied();
    let final_score = ends.last().and_then(|r| at(r));
    let after_own_training = stages.last().and_then(|&s| row_of(s)).and_then(at);
    let forgetting = stages.first().and_then(|&first| {
        let earlier: Vec<f64> = ends[..ends.len().saturating_sub(1)]
            .iter()
            .filter(|r| r.stage_index >= first)
            .filter_map(|r| at(r))
            .collect();
        let best = earlier.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        (!earlier.is_empty()).then_some(best).zip(final_score).map(|(b, f)| b - f)
    });
    let hns = |s: f64| super::human_normalized(game_id, s);
    let (forgetting_normalized, normalized_by) = match super::baseline(game_id) {
        Some((random, human)) => (forgetting.map(|f| f / (human - random)), "human"),
        None => (
            forgetting.filter(|_| max_abs_return > 0.0).map(|f| f / max_abs_return),
            "max_abs_return",
        ),
    };
    let zero_shot_before_training = stages
        .first()
        .filter(|&&s| s > 0)
        .and_then(|&s| ends.iter().rev().find(|r| r.stage_index < s))
        .and_then(|r| at(r));
    GameMetrics {
        game: game.to_string(),
        trained: !stages.is_empty(),
        stages,
        after_own_training,
        final_score,
        forgetting,
        forgetting_normalized,
        normalized_by,
        zero_shot_before_training,
        zero_shot_human_normalized: zero_shot_before_training.and_then(hns),
        final_human_normalized: final_score.and_then(hns),
    }
}

/// Continual World's forward transfer of a game's training curve against a scratch curve of
/// the same game (Wolczyk et al. 2021): `(AUC - AUC_b) / (1 - AUC_b)`, the areas under the two
/// curves normalized to [0, 1]. Returns are min-max normalized over both curves together, both
/// are cut to their common length (episodes), and the area is the mean of the normalized
/// 100-episode moving average (a quarter of the length for shorter curves). 1: the curve is at
/// the best score from the start; 0: no better than scratch; negative: worse. `None` when a
/// curve is empty, the scores never vary, or scratch already sits at the top.
pub fn forward_transfer(run: &[f64], baseline: &[f64]) -> Option<f64> {
    let n = run.len().min(baseline.len());
    if n == 0 {
        return None;
    }
    let (run, baseline) = (&run[..n], &baseline[..n]);
    let lo = run.iter().chain(baseline).copied().fold(f64::INFINITY, f64::min);
    let hi = run.iter().chain(baseline).copied().fold(f64::NEG_INFINITY, f64::max);
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return None;
    }
    let window = 100.min(n / 4).max(1);
    let auc = |c: &[f64]| {
        let normalized: Vec<f64> = c.iter().map(|x| (x - lo) / (hi - lo)).collect();
        let ma = super::stats::moving_average(&normalized, window);
        ma.iter().sum::<f64>() / ma.len() as f64
    };
    let (a, b) = (auc(run), auc(baseline));
    (b < 1.0).then(|| (a - b) / (1.0 - b))
}

/// The matrix and the metrics as markdown, for `report.md`.
pub fn markdown(matrix: &Matrix, metrics: &Metrics) -> String {
    let mut s = String::from(
        "## Evaluation matrix\n\nMean raw score (human-normalized in brackets where a reference exists); rows are points of the run, columns the games. `eval_matrix.csv` has the standard deviations and episode counts.\n\n| point |",
    );
    for g in &matrix.games {
        s.push_str(&format!(" {g} |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(matrix.games.len()));
    s.push('\n');
    for r in &matrix.rows {
        s.push_str(&format!("| {} |", r.label()));
        for c in &r.cells {
            match c {
                Some(c) => match c.human_normalized {
                    Some(h) => s.push_str(&format!(" {:.1} ({h:.2}) |", c.mean)),
                    None => s.push_str(&format!(" {:.1} |", c.mean)),
                },
                None => s.push_str(" - |"),
            }
        }
        s.push('\n');
    }
    s.push_str("\n## Continual-learning metrics\n\nFrom the stage-end rows (single seed: no interval). Forgetting = best stage-end score from the game's own training on, before the end, minus the final score; zero-shot = the score before the game's own first stage.\n\n| game | trained in stages | after own training | final | forgetting | normalized (by) | zero-shot before training | zero-shot human-normalized |\n|---|---|---|---|---|---|---|---|\n");
    let f = |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "-".into());
    for g in &metrics.games {
        let stages: Vec<String> = g.stages.iter().map(|i| (i + 1).to_string()).collect();
        let stages = if stages.is_empty() { "held out".to_string() } else { stages.join(", ") };
        s.push_str(&format!(
            "| {} | {stages} | {} | {} | {} | {} ({}) | {} | {} |\n",
            g.game,
            f(g.after_own_training, 1),
            f(g.final_score, 1),
            f(g.forgetting, 1),
            f(g.forgetting_normalized, 3),
            g.normalized_by,
            f(g.zero_shot_before_training, 1),
            f(g.zero_shot_human_normalized, 3)
        ));
    }
    s.push_str(&format!(
        "\nAverage final human-normalized score: {}. Average normalized forgetting: {}.\n",
        f(metrics.average_final_human_normalized, 3),
        f(metrics.average_forgetting_normalized, 3)
    ));
    s
}
