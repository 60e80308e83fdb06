//! The table over independent draws of one pipeline (examples/attribution.yaml run with
//! several `--set seed=S --set bc.seed=B`): per policy, success on each draw, the mean over
//! draws with its 95% t-interval, and the pooled episodes' Wilson interval; then round 3's
//! gain over BC, the real-only ablation and the matched baseline, paired within each draw,
//! and the world model's agreement with real success per draw.
//!
//! `cargo run --release --example draws -- STORE [PIPELINE_NAME] [--keep DIR]` (default
//! `attribution`); a draw is the newest finished run of each distinct set of overrides.
//! `--keep DIR` also copies each draw's `summary.json` to `DIR/OVERRIDES.json` (the
//! overrides joined by commas), and `draws -- DIR` reads such copies when the store is gone
//! (the committed ones are in `docs/results/attribution/`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flywheel::rl::stats::{Z95, t_interval, wilson};
use serde_json::Value;

fn main() {
    let (mut positional, mut keep) = (Vec::new(), None);
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        if arg == "--keep" {
            let Some(dir) = args.next() else {
                eprintln!("--keep needs a directory");
                std::process::exit(2);
            };
            keep = Some(PathBuf::from(dir));
        } else {
            positional.push(arg);
        }
    }
    let mut positional = positional.into_iter();
    let Some(store) = positional.next().map(PathBuf::from) else {
        eprintln!("usage: draws STORE|DIR [PIPELINE_NAME] [--keep DIR]");
        std::process::exit(2);
    };
    let name = positional.next().unwrap_or_else(|| "attribution".into());
    let found = if store.join("runs").is_dir() {
        draws(&store, &name)
    } else {
        kept(&store)
    };
    let draws = match found {
        Ok(d) if !d.is_empty() => d,
        Ok(_) => {
            eprintln!("{}: no finished run of `{name}`", store.display());
            std::process::exit(1);
        }
        Err(e) => {
            eprintln!("{}: {e}", store.display());
            std::process::exit(1);
        }
    };
    if let Some(dir) = keep
        && let Err(e) = save(&dir, &draws)
    {
        eprintln!("{}: {e}", dir.display());
        std::process::exit(1);
    }
    print!("{}", table(&draws));
}

/// Each draw's summary as `dir/OVERRIDES.json`.
fn save(dir: &Path, draws: &[Draw]) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    for d in draws {
        let file = dir.join(format!("{}.json", d.label.replace(' ', ",")));
        let text = serde_json::to_string_pretty(&d.summary).map_err(|e| e.to_string())?;
        std::fs::write(&file, text + "\n").map_err(|e| format!("{}: {e}", file.display()))?;
    }
    Ok(())
}

/// An evaluation summary, parsed.
fn read_summary(file: &Path) -> Result<Value, String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))
}

/// The summaries `save` kept in `dir`, in name order.
fn kept(dir: &Path) -> Result<Vec<Draw>, String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| e.to_string())?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|file| {
            let summary = read_summary(&file)?;
            let stem = file.file_stem().unwrap_or_default().to_string_lossy();
            Ok(Draw {
                label: stem.replace(',', " "),
                summary,
            })
        })
        .collect()
}

/// One finished run: its overrides and its evaluation summary.
struct Draw {
    label: String,
    summary: Value,
}

fn draws(store: &Path, name: &str) -> Result<Vec<Draw>, String> {
    let runs = store.join("runs");
    let entries = std::fs::read_dir(&runs).map_err(|e| format!("{}: {e}", runs.display()))?;
    let mut newest: BTreeMap<String, (String, PathBuf)> = BTreeMap::new();
    for entry in entries.flatten() {
        let file = entry.path().join("state.json");
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue;
        };
        let state: Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
        if state["name"] != name || state["state"] != "ok" {
            continue;
        }
        let Some(evaluate) = state["stages"]
            .as_array()
            .and_then(|s| s.iter().find(|s| s["name"] == "evaluate"))
            .and_then(|s| s["artifact"].as_str())
        else {
            continue;
        };
        // The artifact as recorded, else under this store (a moved store).
        let recorded = PathBuf::from(evaluate);
        let tail: PathBuf = recorded
            .iter()
            .rev()
            .take(2)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let dir = if recorded.is_dir() {
            recorded
        } else {
            store.join(tail)
        };
        let mut overrides: Vec<String> = state["overrides"]
            .as_array()
            .map(|o| {
                o.iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default();
        overrides.sort();
        let label = if overrides.is_empty() {
            "as committed".into()
        } else {
            overrides.join(" ")
        };
        let started = state["started_at"].as_str().unwrap_or_default().to_owned();
        if newest.get(&label).is_none_or(|(s, _)| *s < started) {
            newest.insert(label, (started, dir.join("summary/summary.json")));
        }
    }
    newest
        .into_iter()
        .map(|(label, (_, file))| {
            let summary = read_summary(&file)?;
            Ok(Draw { label, summary })
        })
        .collect()
}

fn rate(d: &Draw, policy: &str) -> Option<(f64, u64, u64)> {
    let p = &d.summary["policies"][policy];
    Some((
        p["success_rate"].as_f64()?,
        p["successes"].as_u64()?,
        p["episodes"].as_u64()?,
    ))
}

fn pct(v: f64) -> String {
    format!("{:.1}", 100.0 * v)
}

fn interval(values: &[f64]) -> String {
    match t_interval(values) {
        Some((mean, low, high)) => format!("**{}** ({}-{})", pct(mean), pct(low), pct(high)),
        None => values.first().map_or("-".into(), |v| pct(*v)),
    }
}

fn table(draws: &[Draw]) -> String {
    let mut policies: Vec<String> = draws
        .iter()
        .flat_map(|d| {
            d.summary["policies"]
                .as_object()
                .into_iter()
                .flat_map(|p| p.keys().cloned())
        })
        .collect();
    policies.sort();
    policies.dedup();
    let mut out = format!("{} draws: ", draws.len());
    for (i, d) in draws.iter().enumerate() {
        out.push_str(&format!(
            "{}{} = `{}`",
            if i > 0 { ", " } else { "" },
            i + 1,
            d.label
        ));
    }
    out.push_str("\n\n| policy |");
    for i in 0..draws.len() {
        out.push_str(&format!(" {} |", i + 1));
    }
    out.push_str(" mean over draws (95% t) | pooled episodes (Wilson 95%) |\n|---|");
    out.push_str(&"---|".repeat(draws.len() + 2));
    out.push('\n');
    for policy in &policies {
        let rates: Vec<Option<(f64, u64, u64)>> = draws.iter().map(|d| rate(d, policy)).collect();
        out.push_str(&format!("| {policy} |"));
        for r in &rates {
            out.push_str(&format!(" {} |", r.map_or("-".into(), |r| pct(r.0))));
        }
        let present: Vec<(f64, u64, u64)> = rates.iter().flatten().copied().collect();
        let values: Vec<f64> = present.iter().map(|r| r.0).collect();
        let (k, n) = present.iter().fold((0, 0), |(k, n), r| (k + r.1, n + r.2));
        let (low, high) = wilson(k as usize, n as usize, Z95);
        out.push_str(&format!(
            " {} | {} ({}-{}) of {n} |\n",
            interval(&values),
            pct(k as f64 / n.max(1) as f64),
            pct(low),
            pct(high)
        ));
    }
    out.push_str("\nPaired within each draw (points):\n\n| difference |");
    for i in 0..draws.len() {
        out.push_str(&format!(" {} |", i + 1));
    }
    out.push_str(" mean (95% t) |\n|---|");
    out.push_str(&"---|".repeat(draws.len() + 1));
    out.push('\n');
    for (a, b) in [
        ("refined_round_3", "bc"),
        ("refined_round_3", "real_only_round_3"),
        ("refined_round_3", "online_ppo_matched"),
        ("refined_round_3", "online_ppo"),
        ("real_only_round_3", "bc"),
        ("online_ppo_matched", "bc"),
        ("oracle_round_3", "bc"),
    ] {
        let diffs: Vec<Option<f64>> = draws
            .iter()
            .map(|d| Some(rate(d, a)?.0 - rate(d, b)?.0))
            .collect();
        if diffs.iter().all(Option::is_none) {
            continue;
        }
        out.push_str(&format!("| {a} - {b} |"));
        for v in &diffs {
            out.push_str(&format!(
                " {} |",
                v.map_or("-".into(), |v| format!("{:+.1}", 100.0 * v))
            ));
        }
        let values: Vec<f64> = diffs.iter().flatten().copied().collect();
        out.push_str(&format!(" {} |\n", interval(&values)));
    }
    out.push_str("\nImagined against real success across policies (evaluate's judge_agreement):\n\n| draw | policies | imagined episodes each | Pearson | Spearman |\n|---|---|---|---|---|\n");
    for (i, d) in draws.iter().enumerate() {
        let a = &d.summary["judge_agreement"];
        if a.is_null() {
            out.push_str(&format!("| {} | - | - | - | - |\n", i + 1));
            continue;
        }
        let r = |k: &str| a[k].as_f64().map_or("-".into(), |v| format!("{v:.2}"));
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            i + 1,
            a["policies"],
            a["imagined_episodes"],
            r("pearson"),
            r("spearman")
        ));
    }
    out
}
