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

const TABLE_HEAD: &str = "RMSE (m) | Max (m) | Mean ± std (m) | rot RMSE (°)";

fn fmt_row(r: &Row) -> String {
    format!(
        "{:.4} | {:.4} | {:.4} ± {:.4} | {:.3}",
        r.rmse, r.max, r.mean, r.std, r.rot_rmse_deg
    )
}

fn holds(ok: bool) -> &'static str {
    if ok { "**holds**" } else { "**does not hold**" }
}

fn rmse_of(rows: &[Row], table: Table, method: Method, row: &str, c: Option<Condition>) -> f64 {
    rows.iter()
        .find(|r| r.table == table && r.method == method && r.row == row && r.condition == c)
        .map_or(f64::NAN, |r| r.rmse)
}

/// Title, dataset, configuration, metric and command.
pub fn header(
    ds: &Dataset,
    data: &Path,
    cameras: &[String],
    config_name: &str,
    cfg: &AftConfig,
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
        "AFT configuration `{config_name}`: d_model {}, {}+{} layers, {} heads, d_ff {}; {} epochs × {} windows of {} s, batch {}, lr {}, seed {}.  ",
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
        t.seed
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
        holds(worst.as_deref() == Some("F")),
        worst.unwrap_or_default(),
        holds(best.as_deref() == Some("All")),
        best.unwrap_or_default(),
        holds(by("F+B") < by("F+FR+FL")),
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
    let t2: Vec<f64> = rows.iter().map(|r| r.rmse).collect();
    if let [full, equi, none, no_se] = t2[..] {
        let _ = writeln!(
            md,
            "\nPaper: the full model beats every ablation — {}; −D-None beats −D-Equi — {} ({none:.4} vs {equi:.4} m); \
             −SE costs little (paper +3 %; here {:+.0} %).\n",
            holds(full < equi && full < none && full < no_se),
            holds(none < equi),
            100.0 * (no_se / full - 1.0)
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
                    " {:.4} | {:.4} | {:.4} ± {:.4} |",
                    r.rmse, r.max, r.mean, r.std
                );
            }
        }
        let _ = writeln!(md, "{line}");
    }
    let rm = |m: Method, c: Condition| cell(m, Some(c)).map_or(f64::NAN, |r| r.rmse);
    let aft_best = t.conditions.iter().all(|&(c, _)| {
        let a = rm(Method::Aft, c);
        a < rm(Method::Ekf, c)
            && a < rm(Method::SingleCamera, c)
            && a < rm(Method::Interpolation, c)
    });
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
        holds(aft_best),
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
                "| {} | {} | {} | {:.3} | {:.3} | {:.2} | {:.2} |",
                m.name(),
                m.look_ahead_s(),
                fmt_row(r),
                r.ape_m,
                r.rpe_50m_m,
                r.heading_deg,
                r.path_err_pct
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
        // "X vs Y — holds/does not hold", lower is better (`strict`: a tie does not hold); `unit`
        // follows both figures (°, %) or, metres, the second only.
        let vs = |x: f64, y: f64, digits: usize, unit: &str, strict: bool| {
            let better = if strict { x < y } else { x <= y };
            let first = if unit == " m" { "" } else { unit };
            format!(
                "{x:.digits$}{first} vs {y:.digits$}{unit} — {}",
                holds(better)
            )
        };
        let _ = writeln!(
            md,
            "\nAt equal look-ahead. Causal — AFT-VO against the EKF: per step {}; APE {}; heading drift {}; \
             path-length error {}. 1 s — AFT-VO with a 1 s lag against the 1 s-lag smoother: per step {}; APE {}. \
             The default fusion (up to 1 s of look-ahead) against the EKF: APE {}; heading drift {}; \
             path-length error {}.",
            vs(ac.rmse, e.rmse, 4, " m", true),
            vs(ac.ape_m, e.ape_m, 3, " m", true),
            vs(ac.heading_deg, e.heading_deg, 2, "°", false),
            vs(ac.path_err_pct, e.path_err_pct, 2, " %", false),
            vs(al.rmse, sm.rmse, 4, " m", true),
            vs(al.ape_m, sm.ape_m, 3, " m", true),
            vs(a.ape_m, e.ape_m, 3, " m", true),
            vs(a.heading_deg, e.heading_deg, 2, "°", false),
            vs(a.path_err_pct, e.path_err_pct, 2, " %", false),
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
