//! The report's markdown, one function per section, from typed rows; each of the paper's
//! orderings gets a computed "holds / does not hold".

use crate::methods::Method;
use crate::results::{Row, Table};
use crate::runs::TrainedRun;
use crate::tables::{Degradation, Ideal, TABLE3, Table3};
use aftvo_core::dataset::{Condition, Dataset, Split};
use aftvo_filter::ekf::EkfConfig;
use aftvo_filter::tune::GridPoint;
use aftvo_nn::config::AftConfig;
use std::fmt::Write as _;
use std::path::Path;

/// A row's figure and its spread over seeds.
type Figure = fn(&Row) -> (f64, f64);

const TABLE_HEAD: &str = "RMSE (m) | Max (m) | Mean ± std (m) | rot RMSE (°)";

/// A figure of a row, with its spread over training seeds when it has several (`0.0427 ± 0.0012
/// (3 seeds)` is written `0.0427 ±0.0012`: the std over seeds, not the per-pair std).
fn fig(r: &Row, value: f64, sd: f64, digits: usize) -> String {
    if r.seeds > 1 {
        format!("{value:.digits$} ±{sd:.digits$}")
    } else {
        format!("{value:.digits$}")
    }
}

fn fmt_row(r: &Row) -> String {
    format!(
        "{} | {:.4} | {:.4} ± {:.4} | {:.3}",
        fig(r, r.rmse, r.spread.rmse, 4),
        r.max,
        r.mean,
        r.std,
        r.rot_rmse_deg
    )
}

/// What the data says of an ordering "a is lower than b" (or "no worse than b").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// It holds, by more than the spread over training seeds.
    Holds,
    /// The opposite holds, by more than the spread.
    DoesNotHold,
    /// The difference is within the spread over training seeds.
    WithinSpread,
}

impl Verdict {
    /// "a < b" for figures `a ± sa` and `b ± sb` (std over seeds; 0 for one seed or a method that
    /// trains nothing): it holds when b − a exceeds the spread √(sa² + sb²), does not hold when
    /// a − b does, and is within the spread otherwise. Without spread a tie does not hold.
    pub fn lower(a: f64, sa: f64, b: f64, sb: f64) -> Verdict {
        let spread = sa.hypot(sb);
        if spread > 0.0 {
            if b - a > spread {
                Verdict::Holds
            } else if a - b > spread {
                Verdict::DoesNotHold
            } else {
                Verdict::WithinSpread
            }
        } else if a < b {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        }
    }

    /// "a ≤ b" (no worse): holds when a ≤ b, does not hold when a − b exceeds the spread, and is
    /// within the spread otherwise.
    pub fn no_worse(a: f64, sa: f64, b: f64, sb: f64) -> Verdict {
        if a <= b {
            Verdict::Holds
        } else if a - b > sa.hypot(sb) {
            Verdict::DoesNotHold
        } else {
            Verdict::WithinSpread
        }
    }

    /// Several orderings at once: does not hold if any does not, holds if all do, else within
    /// the spread.
    pub fn all(v: impl IntoIterator<Item = Verdict>) -> Verdict {
        let v: Vec<Verdict> = v.into_iter().collect();
        if v.contains(&Verdict::DoesNotHold) {
            Verdict::DoesNotHold
        } else if v.iter().all(|x| *x == Verdict::Holds) {
            Verdict::Holds
        } else {
            Verdict::WithinSpread
        }
    }

    /// As the report writes it.
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Holds => "**holds**",
            Verdict::DoesNotHold => "**does not hold**",
            Verdict::WithinSpread => "**within the spread**",
        }
    }
}

/// "a's RMSE < b's", with their spreads.
fn lower_rmse(a: &Row, b: &Row) -> Verdict {
    Verdict::lower(a.rmse, a.spread.rmse, b.rmse, b.spread.rmse)
}

fn row_of<'a>(
    rows: &'a [Row],
    table: Table,
    method: Method,
    row: &str,
    c: Option<Condition>,
) -> Option<&'a Row> {
    rows.iter()
        .find(|r| r.table == table && r.method == method && r.row == row && r.condition == c)
}

fn rmse_of(rows: &[Row], table: Table, method: Method, row: &str, c: Option<Condition>) -> f64 {
    row_of(rows, table, method, row, c).map_or(f64::NAN, |r| r.rmse)
}

/// Title, dataset, configuration, metric and command.
pub fn header(
    ds: &Dataset,
    data: &Path,
    cameras: &[String],
    config_name: &str,
    cfg: &AftConfig,
    seeds: &[u64],
    command: &str,
) -> String {
    let mut md = String::new();
    let n_split = |s: Split| ds.entries(Some(s)).count();
    let _ = writeln!(md, "# AFT-VO experiments on `{}`\n", data.display());
    let _ = writeln!(
        md,
        "Dataset: preset `{}`, seed {}, {} sequences (train {}, val {}, test {}); cameras {}.  ",
        ds.index.preset,
        ds.index.seed,
        ds.index.sequences.len(),
        n_split(Split::Train),
        n_split(Split::Val),
        n_split(Split::Test),
        cameras.join(", ")
    );
    let (m, t) = (&cfg.model, &cfg.train);
    let _ = writeln!(
        md,
        "AFT configuration `{config_name}`: d_model {}, {}+{} layers, {} heads, d_ff {}; {} epochs × {} windows of {} s, batch {}, lr {}, {}.  ",
        m.d_model,
        m.encoder_layers,
        m.decoder_layers,
        m.n_heads,
        m.d_ff,
        t.epochs,
        t.windows_per_epoch,
        t.window_s,
        t.batch_size,
        t.lr,
        if seeds.len() > 1 {
            format!(
                "seeds {}: every AFT variant of Tables I–III is trained once per seed, its figures are the \
                 mean over seeds ±the standard deviation over seeds, and an ordering holds (does not hold) \
                 only by more than the two figures' combined spread √(s₁² + s₂²), else it is within the \
                 spread; the camera-loss study and the `ideal` preset use seed {}",
                seeds
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(", "),
                seeds[0]
            )
        } else {
            format!("seed {}", t.seed)
        }
    );
    let _ = writeln!(
        md,
        "Metric: RPE of evo (translation, delta 1 query = 0.1 s at the ground-truth stamps, no alignment), \
         pooled over every pair of the test split; rotation column: RPE rotation angle.  \nCommand: `{command}`\n"
    );
    md
}

/// The EKF's grid search.
pub fn ekf(cfg: &EkfConfig, points: &[GridPoint]) -> String {
    format!(
        "EKF: process noise grid-searched on the train split ({} filters, `ekf/tuning.csv`): q_linear {} m²/s³, \
         q_angular {} rad²/s³, stamp {}, gate {} (train RPE {:.4} m); `ekf/ekf.toml`.\n\n",
        points.len(),
        cfg.q_linear,
        cfg.q_angular,
        cfg.stamp.name(),
        cfg.gate,
        points.first().map_or(f64::NAN, |p| p.rmse)
    )
}

/// Table I.
pub fn table1(rows: &[Row]) -> String {
    let mut md = String::from(
        "## Table I — camera sets\n\nEach AFT row is a model trained and tested with those cameras; \
         the EKF column fuses the same cameras, its process noise grid-searched for them (`ekf-<set>/`).\n\n",
    );
    let _ = writeln!(md, "| Cameras | AFT {TABLE_HEAD} | EKF RMSE (m) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    let aft: Vec<&Row> = rows.iter().filter(|r| r.method == Method::Aft).collect();
    for r in &aft {
        let ekf = rmse_of(rows, Table::I, Method::Ekf, &r.row, None);
        let _ = writeln!(md, "| {} | {} | {ekf:.4} |", r.row, fmt_row(r));
    }
    let by = |k: &str| rmse_of(rows, Table::I, Method::Aft, k, None);
    let set = |k: &str| row_of(rows, Table::I, Method::Aft, k, None);
    // "k is worst": every other set is lower; "k is best": k is lower than every other.
    let extreme = |k: &str, worst: bool| match set(k) {
        Some(x) => Verdict::all(aft.iter().filter(|r| r.row != k).map(|o| {
            if worst {
                lower_rmse(o, x)
            } else {
                lower_rmse(x, o)
            }
        })),
        None => Verdict::DoesNotHold,
    };
    let worst = aft
        .iter()
        .max_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .map(|r| r.row.clone());
    let best = aft
        .iter()
        .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .map(|r| r.row.clone());
    let _ = writeln!(
        md,
        "\nPaper: F alone is worst — {} (worst here: {}); All is best — {} (best here: {}); \
         F+B beats F+FR+FL — {} ({:.4} vs {:.4} m).\n",
        extreme("F", true).text(),
        worst.unwrap_or_default(),
        extreme("All", false).text(),
        best.unwrap_or_default(),
        match (set("F+B"), set("F+FR+FL")) {
            (Some(a), Some(b)) => lower_rmse(a, b),
            _ => Verdict::DoesNotHold,
        }
        .text(),
        by("F+B"),
        by("F+FR+FL")
    );
    md
}

/// Table II (rows in [`crate::tables::TABLE2`]'s order).
pub fn table2(rows: &[Row]) -> String {
    let mut md = String::from(
        "## Table II — modules\n\n−D-Equi: positional encoding by token order (cameras assumed equidistant); \
         −D-None: no time information; −SE: no source encoding.\n\n",
    );
    let _ = writeln!(md, "| Ablation | {TABLE_HEAD} |");
    let _ = writeln!(md, "|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(md, "| {} | {} |", r.row, fmt_row(r));
    }
    if let [full, equi, none, no_se] = rows {
        let _ = writeln!(
            md,
            "\nPaper: the full model beats every ablation — {}; −D-None beats −D-Equi — {} ({} vs {} m); \
             −SE costs little (paper +3 %; here {:+.0} %).\n",
            Verdict::all([equi, none, no_se].map(|o| lower_rmse(full, o))).text(),
            lower_rmse(none, equi).text(),
            fig(none, none.rmse, none.spread.rmse, 4),
            fig(equi, equi.rmse, equi.spread.rmse, 4),
            100.0 * (no_se.rmse / full.rmse - 1.0)
        );
    }
    md
}

/// Table III with its plots.
pub fn table3(t: &Table3) -> String {
    let mut md = format!(
        "## Table III — conditions\n\nSingle camera: {}'s measurements dead-reckoned (the MDN-VO row); \
         the others fuse every camera. Methods are grouped by what they have seen when they output a pose \
         (look-ahead): the causal ones only measurements arrived by the query (the EKF, with mid-interval \
         stamps, up to half a frame after it); interpolation needs every camera's next frame; the RTS smoother \
         with a 1 s lag and AFT-VO as `aftvo fuse` runs it (2 s windows every 1 s) up to 1 s after it. \
         `AFT-VO, causal` and `AFT-VO, 1 s lag` are the same model with a window ending at (1 s after) every \
         query, so they compare with the EKF and the smoothers at exactly equal look-ahead. Each window \
         estimates every step it holds: `AFT-VO, causal steps` composes each step as its deciding window \
         estimated it (never corrected, like dead reckoning); `AFT-VO, causal` reads them as the run chose on \
         its validation split — the same steps, or the steps corrected towards the latest estimate of the pose \
         (`aftvo fuse --poses`), as the EKF's state carries its corrections of the recent past. Here: {}.\n\n",
        t.single_camera, t.causal_poses
    );
    let mut head = String::from("| Method |");
    let mut rule = String::from("|---|");
    for (c, n) in &t.conditions {
        let _ = write!(head, " {} ({n} seq.) RMSE | Max | Mean ± std |", c.name());
        rule += "---|---|---|";
    }
    let _ = writeln!(md, "{head}\n{rule}");
    let cell =
        |m: Method, c: Option<Condition>| t.rows.iter().find(|r| r.method == m && r.condition == c);
    for m in TABLE3 {
        let mut line = format!("| {} |", m.name());
        for (c, _) in &t.conditions {
            if let Some(r) = cell(m, Some(*c)) {
                let _ = write!(
                    line,
                    " {} | {:.4} | {:.4} ± {:.4} |",
                    fig(r, r.rmse, r.spread.rmse, 4),
                    r.max,
                    r.mean,
                    r.std
                );
            }
        }
        let _ = writeln!(md, "{line}");
    }
    let rm = |m: Method, c: Condition| cell(m, Some(c)).map_or(f64::NAN, |r| r.rmse);
    let aft_best = Verdict::all(t.conditions.iter().flat_map(|&(c, _)| {
        [Method::Ekf, Method::SingleCamera, Method::Interpolation].map(|o| {
            match (cell(Method::Aft, Some(c)), cell(o, Some(c))) {
                (Some(a), Some(b)) => lower_rmse(a, b),
                _ => Verdict::DoesNotHold,
            }
        })
    }));
    let ekf_vs_single: Vec<String> = t
        .conditions
        .iter()
        .map(|&(c, _)| {
            let better = rm(Method::Ekf, c) < rm(Method::SingleCamera, c);
            format!(
                "{} in {}",
                if better { "better" } else { "worse" },
                c.name()
            )
        })
        .collect();
    let _ = writeln!(
        md,
        "\nPaper: AFT-VO is best in every condition — {}; the EKF beats the single camera in daylight and rain \
         but not at night — here it is {}.\n",
        aft_best.text(),
        ekf_vs_single.join(", ")
    );
    let _ = writeln!(
        md,
        "Overall (all conditions), the paper's per-step RPE beside the whole trajectories (means over \
         sequences: APE after SE(3) alignment, RPE over 50 m of path, heading drift from the first to the \
         last pose, path-length error):\n\n\
         | Method | look-ahead (s) | {TABLE_HEAD} | APE (m) | RPE/50 m (m) | heading (°) | path err (%) |\n\
         |---|---|---|---|---|---|---|---|---|---|"
    );
    for m in TABLE3 {
        if let Some(r) = cell(m, None) {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {} |",
                m.name(),
                m.look_ahead_s(),
                fmt_row(r),
                fig(r, r.ape_m, r.spread.ape_m, 3),
                fig(r, r.rpe_50m_m, r.spread.rpe_50m_m, 3),
                fig(r, r.heading_deg, r.spread.heading_deg, 2),
                fig(r, r.path_err_pct, r.spread.path_err_pct, 2)
            );
        }
    }
    let all = |m: Method| cell(m, None);
    if let (Some(a), Some(ac), Some(al), Some(e), Some(sm)) = (
        all(Method::Aft),
        all(Method::AftCausal),
        all(Method::AftLag),
        all(Method::Ekf),
        all(Method::Smoother),
    ) {
        // "X vs Y — verdict", lower is better (`strict`: lower, else no worse); `unit` follows
        // both figures (°, %) or, metres, the second only.
        let vs = |x: &Row, y: &Row, f: Figure, digits: usize, unit: &str, strict: bool| {
            let ((a, sa), (b, sb)) = (f(x), f(y));
            let verdict = if strict {
                Verdict::lower(a, sa, b, sb)
            } else {
                Verdict::no_worse(a, sa, b, sb)
            };
            let first = if unit == " m" { "" } else { unit };
            format!(
                "{}{first} vs {}{unit} — {}",
                fig(x, a, sa, digits),
                fig(y, b, sb, digits),
                verdict.text()
            )
        };
        let rpe: Figure = |r| (r.rmse, r.spread.rmse);
        let ape: Figure = |r| (r.ape_m, r.spread.ape_m);
        let heading: Figure = |r| (r.heading_deg, r.spread.heading_deg);
        let path: Figure = |r| (r.path_err_pct, r.spread.path_err_pct);
        let _ = writeln!(
            md,
            "\nAt equal look-ahead. Causal — AFT-VO against the EKF: per step {}; APE {}; heading drift {}; \
             path-length error {}. 1 s — AFT-VO with a 1 s lag against the 1 s-lag smoother: per step {}; APE {}. \
             The default fusion (up to 1 s of look-ahead) against the EKF: APE {}; heading drift {}; \
             path-length error {}.",
            vs(ac, e, rpe, 4, " m", true),
            vs(ac, e, ape, 3, " m", true),
            vs(ac, e, heading, 2, "°", false),
            vs(ac, e, path, 2, " %", false),
            vs(al, sm, rpe, 4, " m", true),
            vs(al, sm, ape, 3, " m", true),
            vs(a, e, ape, 3, " m", true),
            vs(a, e, heading, 2, "°", false),
            vs(a, e, path, 2, " %", false),
        );
    }
    let _ = writeln!(
        md,
        "\n### Trajectories (first test sequence of each condition)\n"
    );
    for (title, file) in &t.plots {
        let _ = writeln!(md, "![{title}]({file})\n");
    }
    md
}

/// The camera-loss study.
pub fn degradation(d: &Degradation) -> String {
    let mut md = String::from(
        "## Beyond the paper — cameras lost at test time\n\nThe full model (trained with every camera) and the EKF, \
         tested with cameras removed from the test measurements; each row pools every removal of that size listed.\n\n",
    );
    let _ = writeln!(
        md,
        "| Cameras at test | removed (each in turn) | AFT RMSE (m) | AFT Max | EKF RMSE (m) | EKF Max |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for pair in d.rows.chunks(2) {
        if let [a, e] = pair {
            let kept = a.row.trim_end_matches(" cameras");
            let _ = writeln!(
                md,
                "| {kept} | {} | {:.4} | {:.4} | {:.4} | {:.4} |",
                a.cameras, a.rmse, a.max, e.rmse, e.max
            );
        }
    }
    let _ = writeln!(md, "\n![degradation]({})\n", d.plot);
    md
}

/// The `ideal` preset; `nuscenes_ratio` is the AFT/EKF RMSE ratio on the main dataset.
pub fn ideal(i: &Ideal, nuscenes_ratio: f64) -> String {
    let mut md = format!(
        "## Beyond the paper — the `ideal` preset\n\nUnbiased, white, calibrated single-component measurements \
         (no failures), same rig and driving, {} sequences (`data-ideal/`). The EKF's model is nearly exact here; \
         its grid search chose q_linear {}, q_angular {}, gate {} (train RPE {:.4} m).\n\n",
        i.sequences, i.ekf.q_linear, i.ekf.q_angular, i.ekf.gate, i.ekf_train_rmse
    );
    let _ = writeln!(md, "| Method | {TABLE_HEAD} |\n|---|---|---|---|---|");
    for r in &i.rows {
        let _ = writeln!(md, "| {} | {} |", r.row, fmt_row(r));
    }
    let get = |m: Method| {
        i.rows
            .iter()
            .find(|r| r.method == m)
            .map_or(f64::NAN, |r| r.rmse)
    };
    let _ = writeln!(
        md,
        "\nExpected: the EKF is close to optimal here, so the AFT should not beat it by much — AFT/EKF RMSE ratio {:.2} \
         (nuScenes preset: {nuscenes_ratio:.2}).\n",
        get(Method::Aft) / get(Method::Ekf)
    );
    md
}

/// The training runs, notes and the list of files.
pub fn runs(runs: &[TrainedRun], notes: &[String], data: &Path, seconds: f64) -> String {
    let mut md = String::from(
        "## Training runs\n\n| Run | Cameras | Time encoding | SE | Epochs | Seed | Training (s) | Windows/s | Best val loss | Parameters |\n",
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in runs {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {:.0} | {:.1} | {:.5} | {} |",
            r.name,
            r.cameras,
            r.time_encoding,
            r.source_encoding,
            r.epochs,
            r.seed,
            r.train_seconds,
            r.windows_per_s,
            r.best_val,
            r.params
        );
    }
    for n in notes {
        let _ = writeln!(md, "\nNote: {n}");
    }
    let _ = writeln!(
        md,
        "\nFiles: `results.csv` / `results.json` (every number above), `traj/<method>/<sequence>.tum` (every estimate; \
         `aftvo eval rpe --gt {}/<sequence>/gt.tum --est traj/aft/<sequence>.tum` reproduces a row), `runs/` (models), `ekf/`.\n\
         Wall time of this report: {seconds:.0} s.",
        data.display()
    );
    md
}

#[cfg(test)]
mod tests {
    use super::Verdict::{self, DoesNotHold, Holds, WithinSpread};
    use crate::results::sample_std;

    #[test]
    fn an_ordering_holds_only_by_more_than_the_spread() {
        // Without spread (one seed, or methods that train nothing): the sign decides, a tie
        // does not hold.
        assert_eq!(Verdict::lower(1.0, 0.0, 2.0, 0.0), Holds);
        assert_eq!(Verdict::lower(2.0, 0.0, 1.0, 0.0), DoesNotHold);
        assert_eq!(Verdict::lower(1.0, 0.0, 1.0, 0.0), DoesNotHold);
        // Spread √(0.3² + 0.4²) = 0.5.
        assert_eq!(Verdict::lower(1.0, 0.3, 1.6, 0.4), Holds);
        assert_eq!(Verdict::lower(1.0, 0.3, 1.4, 0.4), WithinSpread);
        assert_eq!(Verdict::lower(1.4, 0.3, 1.0, 0.4), WithinSpread);
        assert_eq!(Verdict::lower(1.6, 0.3, 1.0, 0.4), DoesNotHold);
        assert_eq!(Verdict::lower(f64::NAN, 0.0, 1.0, 0.0), DoesNotHold);
        // No worse: a tie holds; worse within the spread is within it.
        assert_eq!(Verdict::no_worse(1.0, 0.0, 1.0, 0.0), Holds);
        assert_eq!(Verdict::no_worse(1.1, 0.0, 1.0, 0.0), DoesNotHold);
        assert_eq!(Verdict::no_worse(1.1, 0.1, 1.0, 0.1), WithinSpread);
        assert_eq!(Verdict::no_worse(1.2, 0.1, 1.0, 0.1), DoesNotHold);
        assert_eq!(Verdict::all([Holds, Holds]), Holds);
        assert_eq!(Verdict::all([Holds, WithinSpread]), WithinSpread);
        assert_eq!(
            Verdict::all([WithinSpread, DoesNotHold, Holds]),
            DoesNotHold
        );
        assert_eq!(WithinSpread.text(), "**within the spread**");
    }

    #[test]
    fn the_spread_is_the_sample_standard_deviation() {
        assert_eq!(sample_std(&[3.0]), 0.0);
        assert!((sample_std(&[1.0, 2.0, 3.0, 4.0]) - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
    }
}
