//! `uprise report RESULTS... --out DIR`: the paper's results section (Sec. IV) from `uprise
//! eval` results folders: `report.md` with the tables, side by side with the published numbers
//! (each cited by its table or figure), and PNG figures. A run folder of `uprise train` (its
//! `metrics.csv`) adds its training curve.
//!
//! Items: 1 success rates with 95% intervals (Table "Comparison of Recovery Success Rates");
//! 2 mean joint torque, wheels active vs fixed (Table "Comparison of Average Joint Torque",
//! Figs. torque, torqueunitree); 3 base height over the episode (Fig. height); 4 per-joint
//! peak speed and torque against the limits (Figs. maxvel, meantorque); 5 PCA of the action
//! sequences (Fig. pca); 6 success on the non-flat terrains (Table "Comparison of Recovery
//! Success Rates on non-flat terrain"); 7 repeated pushes (Sec. IV-D, no published number);
//! 8 the failed episodes' initial states.
//!
//! The folder is written beside the target and renamed into place (an earlier report there is
//! replaced), so a failure leaves nothing half-written.
//!
//! `--eval POLICY` (repeatable) makes the results folders first, the paper's way: falls on flat
//! ground, on the five terrains, and with pushes after the recovery. So one command gives the
//! whole section for a set of policies (e.g. ED, baseline and fixed wheels).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Once;

use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::eval::{JointStats, Results, Table};
use crate::pca::Pca;

/// How `report.md` begins: a folder whose `report.md` does not is not replaced.
const REPORT_TITLE: &str = "# uprise report";

/// Arguments of `uprise report`.
#[derive(Args, Clone, Debug)]
pub struct ReportArgs {
    /// Results folders of `uprise eval` (and run folders of `uprise train`, for their curves).
    #[arg(required_unless_present = "eval")]
    pub inputs: Vec<PathBuf>,
    /// Report folder (report.md and the PNGs); an earlier report there is replaced.
    #[arg(long)]
    pub out: PathBuf,
    /// Evaluate this policy first (a file, or a folder holding policy.safetensors; repeat
    /// for more): on flat ground, on the five terrains and with pushes, as the paper does.
    /// Its results folders and its run folder (for the curve) join the inputs.
    #[arg(long = "eval", value_name = "POLICY")]
    pub eval: Vec<PathBuf>,
    /// Where `--eval` writes its results folders (NAME-flat, NAME-mixed, NAME-pushes). One
    /// already there from the same policy, iteration and settings is reused.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// `--eval`: random falls on flat ground; 0 skips.
    #[arg(long, default_value_t = 2048)]
    pub episodes: usize,
    /// `--eval`: falls on the five terrains (difficulty 0.5, the terrain criterion); 0 skips.
    #[arg(long, default_value_t = 500)]
    pub terrain_episodes: usize,
    /// `--eval`: episodes of three 1 m/s pushes, 2 s apart, after the recovery; 0 skips.
    #[arg(long, default_value_t = 256)]
    pub push_episodes: usize,
}

// ------------------------------------------------------------------------------------------
// `--eval`: the evaluations a report is made of
// ------------------------------------------------------------------------------------------

/// A policy file's name for its results folders: its folder's name for
/// `DIR/policy.safetensors`, with `-best` or `-N` for the trainer's `policy_best` and
/// `policy_N`, else the file's stem.
fn policy_name(file: &Path) -> String {
    let dir = file
        .parent()
        .map(|d| {
            if d.as_os_str().is_empty() {
                Path::new(".")
            } else {
                d
            }
        })
        .and_then(|d| d.canonicalize().ok())
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().to_string()))
        .unwrap_or_else(|| "policy".into());
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    match stem.strip_prefix("policy") {
        Some("") => dir,
        Some(rest) if rest.starts_with('_') => format!("{dir}-{}", &rest[1..]),
        _ => stem,
    }
}

/// The evaluations of one policy file: `(folder suffix, eval arguments)`, those of 0
/// episodes left out.
fn evaluations(file: &Path, args: &ReportArgs) -> Vec<(&'static str, crate::eval::EvalArgs)> {
    use crate::eval::EvalArgs;
    let base = EvalArgs::for_policy(file);
    let flat = EvalArgs {
        episodes: args.episodes,
        ..base.clone()
    };
    let mixed = EvalArgs {
        episodes: args.terrain_episodes,
        terrain: "mixed".into(),
        ..base.clone()
    };
    let pushes = EvalArgs {
        episodes: args.push_episodes,
        pushes: 3,
        push_speed: 1.0,
        push_interval: 2.0,
        ..base
    };
    [("flat", flat), ("mixed", mixed), ("pushes", pushes)]
        .into_iter()
        .filter(|(_, e)| e.episodes > 0)
        .collect()
}

/// What an evaluation of a policy records in `metrics.json` that a folder to be reused must
/// match: the policy file at its iteration, the robot it loads (name, motors, wheels) and the
/// episode length of its task.
struct Evaluated {
    file: PathBuf,
    iteration: usize,
    robot: String,
    motors: &'static str,
    wheels: &'static str,
    episode_steps: usize,
}

impl Evaluated {
    /// Loads the policy and its robot as `eval` will, so that a policy which cannot be
    /// evaluated fails before any evaluation runs.
    fn of(policy: &Path) -> Result<Evaluated, String> {
        let file = crate::eval::policy_file(policy);
        let loaded = crate::eval::load_policy(&file)?;
        let robot = crate::eval::policy_robot(&loaded, &file, None, loaded.meta.wheels)
            .map_err(|e| {
                format!(
                    "--eval {}: {e} (`report --eval` takes the policy's own robot; for another, run `uprise eval --robot` and give its results folder)",
                    policy.display()
                )
            })?;
        Ok(Evaluated {
            iteration: loaded.meta.iteration,
            robot: robot.name.clone(),
            motors: crate::eval::motor_name(&robot.model),
            wheels: crate::trajectory::wheel_name(loaded.meta.wheels),
            episode_steps: loaded.meta.task.episode_steps(),
            file,
        })
    }
}

/// Whether the results folder `dir` holds what `eval` would make of `e` now (see
/// [`Evaluated`]; and the falls, batch, terrain, seed and pushes). `Err` says what differs.
fn same_evaluation(dir: &Path, e: &crate::eval::EvalArgs, now: &Evaluated) -> Result<(), String> {
    let path = dir.join("metrics.json");
    if !path.is_file() {
        return Err(format!(
            "{} exists and is not a results folder of `uprise eval`: remove it, or give another --results",
            dir.display()
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let m: crate::eval::Metrics =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let pushes = m.pushes.as_ref().map(|p| p.spec);
    let want_pushes = (e.pushes > 0).then_some(crate::eval::PushSpec {
        count: e.pushes,
        speed: e.push_speed,
        spin: e.push_spin,
        interval_s: e.push_interval,
    });
    let policy = if crate::same_file(Path::new(&m.policy), &now.file) {
        now.file.display().to_string()
    } else {
        m.policy.clone()
    };
    let terrain = |t: &str, d: f64| format!("{t} at difficulty {d}");
    let differs = [
        ("policy", policy, now.file.display().to_string()),
        (
            "iteration",
            m.policy_iteration.to_string(),
            now.iteration.to_string(),
        ),
        ("robot", m.robot.clone(), now.robot.clone()),
        ("motors", m.motors.clone(), now.motors.to_string()),
        ("wheels", m.wheels.clone(), now.wheels.to_string()),
        (
            "episode steps",
            m.recovery_steps.to_string(),
            now.episode_steps.to_string(),
        ),
        ("episodes", m.episodes.to_string(), e.episodes.to_string()),
        // A batch is at most the episodes (`eval` records what it ran).
        (
            "batch",
            m.batch.to_string(),
            e.batch.min(e.episodes).to_string(),
        ),
        (
            "terrain",
            terrain(&m.terrain, m.difficulty),
            terrain(&e.terrain, e.difficulty),
        ),
        ("seed", m.seed.to_string(), e.seed.to_string()),
        ("pushes", format!("{pushes:?}"), format!("{want_pushes:?}")),
        (
            "stochastic",
            m.stochastic.to_string(),
            e.stochastic.to_string(),
        ),
        (
            "task settings",
            format!("{:?}", m.task_set),
            format!("{:?}", e.set),
        ),
    ];
    match differs.iter().find(|(_, there, asked)| there != asked) {
        None => Ok(()),
        Some((what, there, asked)) => Err(format!(
            "{} holds other results ({what} {there}, not {asked}): remove it, or give another --results",
            dir.display()
        )),
    }
}

/// Runs `--eval`'s evaluations (reusing folders that hold the same ones) and returns the
/// folders to add to the report's inputs. Every policy and its robot are loaded and every
/// folder checked before the first evaluation runs.
fn evaluate_policies(args: &ReportArgs) -> Result<Vec<PathBuf>, Box<dyn std::error::Error>> {
    // The report replaces its --out folder whole: results written inside it would go too.
    let abs = |p: &Path| std::path::absolute(p).map_err(|e| format!("{}: {e}", p.display()));
    if abs(&args.results)?.starts_with(abs(&args.out)?) {
        return Err(format!(
            "--results {} is inside --out {}, which the report replaces: give folders apart",
            args.results.display(),
            args.out.display()
        )
        .into());
    }
    let mut plan = Vec::new();
    let mut names: Vec<String> = Vec::new();
    for policy in &args.eval {
        let now = Evaluated::of(policy)?;
        let name = policy_name(&now.file);
        if names.contains(&name) {
            return Err(format!(
                "--eval {}: another --eval has the results name '{name}' (give the policies from folders of different names)",
                policy.display()
            )
            .into());
        }
        names.push(name.clone());
        let run = now.file.parent().filter(|d| d.join("metrics.csv").exists());
        let mut todo = Vec::new();
        for (suffix, mut e) in evaluations(&now.file, args) {
            let out = args.results.join(format!("{name}-{suffix}"));
            let reuse = out.exists();
            if reuse {
                same_evaluation(&out, &e, &now)?;
            }
            e.out = Some(out.clone());
            todo.push((out, reuse, e));
        }
        plan.push((todo, run.map(Path::to_path_buf)));
    }
    let mut folders = Vec::new();
    for (todo, run) in plan {
        for (out, reuse, e) in todo {
            if reuse {
                println!("{}: the same evaluation is there; reused", out.display());
            } else {
                std::fs::create_dir_all(&args.results)
                    .map_err(|e| format!("--results {}: {e}", args.results.display()))?;
                crate::eval::run(e)?;
            }
            folders.push(out);
        }
        folders.extend(run);
    }
    Ok(folders)
}

/// `paths` less the folders given twice (a run folder of two `--eval` policies, or a
/// folder both given and made by `--eval`).
fn distinct_folders(paths: Vec<PathBuf>) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = Vec::new();
    for p in paths {
        if !out.iter().any(|q| crate::same_file(q, &p)) {
            out.push(p);
        }
    }
    out
}

// ------------------------------------------------------------------------------------------
// The paper's published numbers (Deng et al., Learning to Recover, Sec. IV)
// ------------------------------------------------------------------------------------------

/// Table "Comparison of Recovery Success Rates" (`table suc rate`), 2048 falls: robot,
/// strategy, success %.
const PAPER_SUCCESS: [(&str, &str, f64); 4] = [
    ("kyon", "ED", 99.1),
    ("kyon", "baseline", 96.4),
    ("go2w", "ED", 97.8),
    ("go2w", "baseline", 94.1),
];

/// Table "Comparison of Average Joint Torque" (`table torque com`): robot, wheels active,
/// wheels fixed (N m), reduction %, the table's "Max Torque".
const PAPER_TORQUE: [(&str, f64, f64, f64, f64); 2] = [
    ("kyon", 35.776, 42.515, 15.85, 132.0),
    ("go2w", 7.123, 9.657, 26.24, 23.7),
];

/// Fig. `pca` (Sec. IV-B): variance on PC1 and PC2 of the action sequences.
const PAPER_PCA: [(&str, f64, f64); 2] = [("ED", 20.91, 9.72), ("baseline", 17.33, 5.22)];

/// Table "Comparison of Recovery Success Rates on non-flat terrain" (`table suc rate on
/// non-flat`), KYON, the five terrains together: strategy, success %.
const PAPER_TERRAIN: [(&str, f64); 2] = [("ED", 78.6), ("baseline", 61.8)];

/// Fig. `maxvel` (Sec. IV-C): the velocity limits the paper checks against (rad/s).
const PAPER_VEL_LIMIT: [(&str, f64); 2] = [("kyon", 7.6), ("go2w", 20.3)];

// ------------------------------------------------------------------------------------------
// Plotting
// ------------------------------------------------------------------------------------------

const COLORS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(128, 64, 0),
];

fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

const FONT: &str = "sans-serif";

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (no system fonts needed).
fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped by the `dejavu` crate.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Draws into an RGB buffer of `w x h` and writes it as PNG.
fn render(
    path: &Path,
    w: u32,
    h: u32,
    draw: impl FnOnce(&Area) -> DrawResult,
) -> Result<(), String> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root).map_err(|e| format!("{}: {e}", path.display()))?;
        root.present().map_err(|e| e.to_string())?;
    }
    crate::terrain_cmd::write_png(path, w, h, &buf, "uprise report")
}

/// The legend box every chart uses, at `at`.
fn legend<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    at: SeriesLabelPosition,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(at)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .draw()?;
    Ok(())
}

/// One series of a bar chart: name, values, optional error bars `(low, high)`.
type BarSeries = (String, Vec<f64>, Option<Vec<(f64, f64)>>);

/// Error bars `value +- std`.
fn pm(values: &[f64], std: &[f64]) -> Option<Vec<(f64, f64)>> {
    Some(
        values
            .iter()
            .zip(std)
            .map(|(v, s)| (v - s, v + s))
            .collect(),
    )
}

/// One series of a band chart: name, x, mean, std.
type BandSeries = (String, Vec<f64>, Vec<f64>, Vec<f64>);

/// One series of a scatter plot: name, colour, points.
type ScatterSeries = (String, RGBColor, Vec<(f64, f64)>);

/// An axis tick: whole numbers without a decimal point ("1000", not "1000.0").
fn tick(x: f64) -> String {
    if (x - x.round()).abs() < 1e-9 {
        format!("{}", x.round() as i64)
    } else {
        let t = format!("{x:.3}");
        t.trim_end_matches('0').to_string()
    }
}

/// Whether a y axis shows percentages.
fn y_desc_is_percent(desc: &str) -> bool {
    desc.contains("(%)")
}

/// Whether `(lo, hi)` is not a usable range (empty, reversed or NaN).
fn degenerate(lo: f64, hi: f64) -> bool {
    hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater)
}

/// A grouped bar chart: one group per category, one bar per series (value, optional error
/// bar), optional per-category marks across a group (a limit), each with its label.
struct Bars {
    title: String,
    y_desc: String,
    categories: Vec<String>,
    series: Vec<BarSeries>,
    marks: Vec<(String, Vec<Option<f64>>)>,
}

/// Colours of the marks across bar groups.
const MARK_COLORS: [RGBColor; 3] = [RGBColor(200, 0, 0), BLACK, RGBColor(110, 110, 110)];

/// A legend drawn beside the plot (at `x`, from `y` down), so it never covers a bar: each
/// entry a filled box (a series) or a line (a mark).
fn side_legend(root: &Area, x: i32, y: i32, entries: &[(String, RGBColor, bool)]) -> DrawResult {
    let style = TextStyle::from((FONT, 14)).pos(Pos::new(HPos::Left, VPos::Center));
    for (k, (label, c, line)) in entries.iter().enumerate() {
        let yk = y + 22 * k as i32;
        if *line {
            root.draw(&PathElement::new(
                vec![(x, yk), (x + 16, yk)],
                c.stroke_width(3),
            ))?;
        } else {
            root.draw(&Rectangle::new([(x, yk - 7), (x + 16, yk + 7)], c.filled()))?;
        }
        root.draw(&Text::new(label.clone(), (x + 24, yk), style.clone()))?;
    }
    Ok(())
}

/// About how wide `text` is at 14 px (DejaVu Sans averages about 7 px a character).
fn legend_width(entries: &[(String, RGBColor, bool)]) -> u32 {
    let longest = entries
        .iter()
        .map(|e| e.0.chars().count())
        .max()
        .unwrap_or(0);
    if entries.is_empty() {
        0
    } else {
        40 + 7 * longest as u32
    }
}

fn bar_chart(path: &Path, b: &Bars) -> Result<(), String> {
    let n = b.categories.len();
    let g = b.series.len().max(1);
    // A gap slot after each group but the last.
    let slots = (g + 1) as i32;
    let segs = (n as i32 * slots - 1).max(1);
    let mut ymax: f64 = 0.0;
    for (_, v, e) in &b.series {
        for (i, x) in v.iter().enumerate() {
            let top = e.as_ref().map(|e| e[i].1).unwrap_or(*x).max(*x);
            if top.is_finite() {
                ymax = ymax.max(top);
            }
        }
    }
    for (_, l) in &b.marks {
        for x in l.iter().flatten() {
            ymax = ymax.max(*x);
        }
    }
    let ymax = if y_desc_is_percent(&b.y_desc) {
        // Rates: always the whole 0..100 scale, so that a low rate reads as low.
        110.0
    } else if ymax > 0.0 {
        ymax * 1.2
    } else {
        1.0
    };
    let entries: Vec<(String, RGBColor, bool)> = b
        .series
        .iter()
        .enumerate()
        .map(|(s, (name, ..))| (name.clone(), color(s), false))
        .chain(
            b.marks
                .iter()
                .enumerate()
                .map(|(k, (name, _))| (name.clone(), MARK_COLORS[k % MARK_COLORS.len()], true)),
        )
        .collect();
    let side = legend_width(&entries);
    let plot_width = (160 + n as u32 * (g as u32 + 1) * 22).clamp(800, 1600);
    let width = plot_width + side;
    // Labels wider than their category's slot are set vertically, below the axis.
    let longest = b
        .categories
        .iter()
        .map(|c| c.chars().count())
        .max()
        .unwrap_or(0) as u32;
    let vertical = longest * 7 > (plot_width - 100) / n.max(1) as u32;
    let label_area = if vertical { 16 + longest * 7 } else { 40 };
    let height = (520 + label_area).max(80 + 22 * entries.len() as u32);
    render(path, width, height, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(&b.title, (FONT, 22))
            .margin(12)
            .margin_right(12 + side)
            .x_label_area_size(label_area)
            .y_label_area_size(70)
            .build_cartesian_2d((0..segs).into_segmented(), 0f64..ymax)?;
        let cats = b.categories.clone();
        let mid = (g / 2) as i32;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_label_formatter(&|y| tick(*y))
            .x_labels(segs as usize + 1)
            .x_label_formatter(&move |v| match v {
                SegmentValue::CenterOf(i) if i.rem_euclid(slots) == mid && !vertical => {
                    cats.get((i / slots) as usize).cloned().unwrap_or_default()
                }
                _ => String::new(),
            })
            .y_desc(b.y_desc.as_str())
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        if vertical {
            // Drawn here: plotters centres its axis labels on the tick, so a turned one
            // would reach up into the plot.
            let style = TextStyle::from((FONT, 13).into_font().transform(FontTransform::Rotate90))
                .pos(Pos::new(HPos::Left, VPos::Top));
            for (i, c) in b.categories.iter().enumerate() {
                let seg = i as i32 * slots + mid;
                let (x, y) = chart.backend_coord(&(SegmentValue::CenterOf(seg), 0.0));
                root.draw(&Text::new(c.clone(), (x + 7, y + 8), style.clone()))?;
            }
        }
        for (s, (_, vals, errs)) in b.series.iter().enumerate() {
            let c = color(s);
            chart.draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                |(i, &v)| {
                    let seg = i as i32 * slots + s as i32;
                    let mut r = Rectangle::new(
                        [
                            (SegmentValue::Exact(seg), 0.0),
                            (SegmentValue::Exact(seg + 1), v),
                        ],
                        c.filled(),
                    );
                    r.set_margin(0, 0, 1, 1);
                    r
                },
            ))?;
            if let Some(errs) = errs {
                chart.draw_series(
                    vals.iter()
                        .zip(errs)
                        .enumerate()
                        .filter(|(_, (v, _))| v.is_finite())
                        .map(|(i, (_, &(lo, hi)))| {
                            let seg = i as i32 * slots + s as i32;
                            PathElement::new(
                                vec![
                                    (SegmentValue::CenterOf(seg), lo.max(0.0)),
                                    (SegmentValue::CenterOf(seg), hi),
                                ],
                                BLACK.stroke_width(2),
                            )
                        }),
                )?;
            }
        }
        for (k, (_, marks)) in b.marks.iter().enumerate() {
            let c = MARK_COLORS[k % MARK_COLORS.len()];
            chart.draw_series(marks.iter().enumerate().filter_map(|(i, l)| {
                l.map(|l| {
                    let s0 = i as i32 * slots;
                    PathElement::new(
                        vec![
                            (SegmentValue::Exact(s0), l),
                            (SegmentValue::Exact(s0 + g as i32), l),
                        ],
                        c.stroke_width(3),
                    )
                })
            }))?;
        }
        side_legend(root, (plot_width + 4) as i32, 60, &entries)?;
        Ok(())
    })
}

/// Mean curves with a +-1 std band.
struct Bands {
    title: String,
    x_desc: String,
    y_desc: String,
    series: Vec<BandSeries>,
    hlines: Vec<(String, f64)>,
    vlines: Vec<f64>,
}

fn band_chart(path: &Path, b: &Bands) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (_, t, m, s) in &b.series {
        for i in 0..t.len() {
            x0 = x0.min(t[i]);
            x1 = x1.max(t[i]);
            if (m[i] - s[i]).is_finite() && (m[i] + s[i]).is_finite() {
                y0 = y0.min(m[i] - s[i]);
                y1 = y1.max(m[i] + s[i]);
            }
        }
    }
    for (_, y) in &b.hlines {
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if degenerate(x0, x1) {
        x1 = x0 + 1.0;
    }
    if degenerate(y0, y1) {
        y1 = y0 + 1.0;
    }
    let pad = 0.08 * (y1 - y0);
    let (y0, y1) = if y_desc_is_percent(&b.y_desc) {
        (0.0, 105.0)
    } else {
        ((y0 - pad).min(0.0), y1 + pad)
    };
    render(path, 1000, 560, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(&b.title, (FONT, 22))
            .margin(12)
            // Room for the last x label, which is centred on the axis's end.
            .margin_right(36)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_label_formatter(&|x| tick(*x))
            .y_label_formatter(&|y| tick(*y))
            .x_desc(b.x_desc.as_str())
            .y_desc(b.y_desc.as_str())
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        for (i, (name, t, m, s)) in b.series.iter().enumerate() {
            let c = color(i);
            let mut pts: Vec<(f64, f64)> = t
                .iter()
                .zip(m.iter().zip(s))
                .map(|(&x, (&m, &s))| (x, m + s))
                .collect();
            pts.extend(
                t.iter()
                    .zip(m.iter().zip(s))
                    .rev()
                    .map(|(&x, (&m, &s))| (x, m - s)),
            );
            chart.draw_series(std::iter::once(Polygon::new(pts, c.mix(0.2).filled())))?;
            chart
                .draw_series(LineSeries::new(
                    t.iter().cloned().zip(m.iter().cloned()),
                    c.stroke_width(2),
                ))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], c.stroke_width(2))
                });
        }
        for (k, (label, y)) in b.hlines.iter().enumerate() {
            let c = color(k + 5);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x0, *y), (x1, *y)],
                    c.stroke_width(1),
                )))?
                .label(label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], c.stroke_width(1))
                });
        }
        for v in &b.vlines {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(*v, y0), (*v, y1)],
                BLACK.mix(0.5).stroke_width(1),
            )))?;
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })
}

/// A scatter plot of named point sets.
fn scatter_chart(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[ScatterSeries],
    square: Option<f64>,
) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (_, _, p) in series.iter().filter(|_| square.is_none()) {
        for &(x, y) in p {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if degenerate(x0, x1) {
        (x0, x1) = (x0.min(0.0) - 1.0, x1.max(0.0) + 1.0);
    }
    if degenerate(y0, y1) {
        (y0, y1) = (y0.min(0.0) - 1.0, y1.max(0.0) + 1.0);
    }
    let (mut px, mut py) = (0.06 * (x1 - x0), 0.06 * (y1 - y0));
    if let Some(r) = square {
        // A fixed square window, the same scale on both axes.
        (x0, x1, y0, y1, px, py) = (-r, r, -r, r, 0.0, 0.0);
    }
    render(path, 820, 760, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        for (name, c, pts) in series {
            let c = *c;
            chart
                .draw_series(
                    pts.iter()
                        .filter(|p| p.0.is_finite() && p.1.is_finite())
                        .map(|&p| Circle::new(p, 3, c.mix(0.7).filled())),
                )?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 7, y), 4, c.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------------
// Inputs
// ------------------------------------------------------------------------------------------

/// One evaluated results folder with its display names.
struct Input {
    /// Short name for files (the folder name, sanitised).
    tag: String,
    /// Human-readable: robot, label, wheels, terrain.
    desc: String,
    /// The policy's training seed (see [`crate::eval::training_seed`]).
    seed: Option<u64>,
    res: Results,
}

/// A training run folder (metrics.csv).
struct RunCurve {
    tag: String,
    dir: PathBuf,
    table: Table,
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn load_inputs(paths: &[PathBuf]) -> Result<(Vec<Input>, Vec<RunCurve>), String> {
    let mut inputs: Vec<Input> = Vec::new();
    let mut folders = Vec::new();
    let mut given = Vec::new();
    let mut runs = Vec::new();
    for p in paths {
        if !p.is_dir() {
            return Err(format!(
                "{}: not a folder (give results folders of `uprise eval`)",
                p.display()
            ));
        }
        let name = p
            .canonicalize()
            .ok()
            .and_then(|c| c.file_name().map(|s| s.to_string_lossy().to_string()))
            .unwrap_or_else(|| "results".into());
        let mut tag = sanitize(&name);
        while inputs.iter().any(|i| i.tag == tag) || runs.iter().any(|r: &RunCurve| r.tag == tag) {
            tag.push('_');
        }
        if p.join("metrics.json").exists() {
            let mut res = Results::load(p)?;
            // Motors with torque-speed lines are another robot for every table: a group
            // of their own, beside the same robot's ideal-motor results.
            if res.metrics.motors == "dc" {
                res.metrics.robot.push_str("-dc");
            }
            // The seed read again from the policy's folder where the path metrics.json names
            // (relative to where `eval` ran) is still there: folders made before eval followed
            // a fine-tune's `init` hold the fine-tune's own seed, older ones none.
            let policy = Path::new(&res.metrics.policy);
            let seed = match crate::eval::training_seed(policy) {
                Some(s) => Some(s),
                // A fine-tune whose start is gone: its recorded seed may be its own.
                None if crate::eval::is_fine_tune(policy) => None,
                None => res.metrics.training_seed,
            };
            let m = &res.metrics;
            let mut desc = format!("{} {} {}", m.robot, m.label, m.wheels);
            if m.terrain != "flat" {
                desc.push_str(&format!(" {}", m.terrain));
            }
            if pushed(m) {
                desc.push_str(" pushed");
            }
            folders.push(name);
            given.push(p.display().to_string());
            inputs.push(Input {
                tag,
                desc,
                seed,
                res,
            });
        } else if p.join("metrics.csv").exists() {
            let path = p.join("metrics.csv");
            let text =
                std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let table = Table::parse(&text, &path)?;
            runs.push(RunCurve {
                tag,
                dir: p.clone(),
                table,
            });
        } else {
            return Err(format!(
                "{}: neither a results folder (metrics.json) nor a run folder (metrics.csv); evaluate a policy with `uprise eval --policy FILE --out DIR` first",
                p.display()
            ));
        }
    }
    // Several of one kind are told apart by seed where theirs is their own (runs of other
    // seeds), else by folder (one policy evaluated twice, or runs of one seed). All of them,
    // the first too, so that no name depends on the order the folders were given in.
    let kinds: Vec<String> = inputs.iter().map(|i| i.desc.clone()).collect();
    for k in 0..inputs.len() {
        let same: Vec<usize> = (0..inputs.len())
            .filter(|&j| kinds[j] == kinds[k])
            .collect();
        if same.len() == 1 {
            continue;
        }
        let seed = inputs[k].seed;
        let own_seed = same.iter().filter(|&&j| inputs[j].seed == seed).count() == 1;
        inputs[k].desc = match seed {
            Some(s) if own_seed => format!("{} seed {s}", kinds[k]),
            _ => format!("{} ({})", kinds[k], folders[k]),
        };
    }
    // Folders of one name in different places (runs/a/eval, runs/b/eval): their paths.
    let names: Vec<String> = inputs.iter().map(|i| i.desc.clone()).collect();
    for k in 0..inputs.len() {
        if names.iter().filter(|n| **n == names[k]).count() > 1 {
            inputs[k].desc = format!("{} ({})", kinds[k], given[k]);
        }
    }
    Ok((inputs, runs))
}

/// The paper's terrain figure beside a results folder: KYON's, driven wheels, over the five
/// terrains together, so only beside such a folder of the same strategy.
fn paper_terrain(m: &crate::eval::Metrics) -> Option<&'static (&'static str, f64)> {
    PAPER_TERRAIN.iter().find(|p| {
        p.0 == m.label
            && paper_robot(&m.robot) == Some("kyon")
            && m.wheels == "active"
            && m.terrain == "mixed"
    })
}

/// Whether an evaluation pushed its robots (then its falls repeat a flat folder's).
fn pushed(m: &crate::eval::Metrics) -> bool {
    m.pushes.as_ref().is_some_and(|p| p.spec.count > 0)
}

/// The flat-ground inputs of one robot, strategy and wheel mode without pushes, in the
/// order given.
fn of_kind<'a>(flat: &[&'a Input], robot: &str, label: &str, wheels: &str) -> Vec<&'a Input> {
    flat.iter()
        .copied()
        .filter(|i| {
            let m = &i.res.metrics;
            m.robot == robot && m.label == label && m.wheels == wheels && !pushed(m)
        })
        .collect()
}

/// Pairs `a` with `b` by training seed, each at most once, in `a`'s order; the rest are
/// listed alone (`a`'s, then `b`'s). One of each with no seed in common still pair (a
/// comparison of two runs, as the report made before it knew seeds).
fn pair_by_seed<'a>(
    a: &[&'a Input],
    b: &[&'a Input],
) -> Vec<(Option<&'a Input>, Option<&'a Input>)> {
    if let ([x], [y]) = (a, b) {
        return vec![(Some(*x), Some(*y))];
    }
    let mut used = vec![false; b.len()];
    let mut out: Vec<(Option<&Input>, Option<&Input>)> = Vec::new();
    let mut alone = Vec::new();
    for x in a {
        let m = (0..b.len()).find(|&k| !used[k] && x.seed.is_some() && b[k].seed == x.seed);
        match m {
            Some(k) => {
                used[k] = true;
                out.push((Some(*x), Some(b[k])));
            }
            None => alone.push((Some(*x), None)),
        }
    }
    out.extend(alone);
    out.extend(
        (0..b.len())
            .filter(|&k| !used[k])
            .map(|k| (None, Some(b[k]))),
    );
    out
}

/// The names of a pair's results, with their training seed: once when they share it.
fn pair_names(pair: &[Option<&Input>]) -> String {
    let sides: Vec<&Input> = pair.iter().flatten().copied().collect();
    let names = |with_seed: bool| {
        sides
            .iter()
            .map(|i| match i.seed {
                Some(s) if with_seed => format!("{} (seed {s})", i.desc),
                _ => i.desc.clone(),
            })
            .collect::<Vec<_>>()
            .join(" / ")
    };
    match sides[0].seed {
        // Names that tell their seed already ("... seed 3") need no more.
        Some(s)
            if sides
                .iter()
                .all(|i| i.desc.ends_with(&format!(" seed {s}"))) =>
        {
            names(false)
        }
        Some(s) if sides.iter().all(|i| i.seed == Some(s)) => {
            format!("{} (seed {s})", names(false))
        }
        _ => names(true),
    }
}

/// A training seed for a table cell.
fn seed_cell(seed: Option<u64>) -> String {
    seed.map_or("-".into(), |s| s.to_string())
}

// ------------------------------------------------------------------------------------------
// Numbers
// ------------------------------------------------------------------------------------------

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

fn num(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "-".into()
    }
}

fn opt_num(x: Option<f64>, digits: usize) -> String {
    x.map(|v| num(v, digits)).unwrap_or_else(|| "-".into())
}

fn paper_robot(robot: &str) -> Option<&'static str> {
    match robot.strip_suffix("-dc").unwrap_or(robot) {
        "go2w" => Some("go2w"),
        "kyon" => Some("kyon"),
        _ => None,
    }
}

fn robot_title(robot: &str) -> String {
    if let Some(r) = robot.strip_suffix("-dc") {
        return format!("{}, DC motors", robot_title(r));
    }
    match robot {
        "go2w" => "Go2-W".into(),
        "kyon" => "KYON".into(),
        r => r.into(),
    }
}

/// Mean and std across episodes, per step, of a `[episodes][len]` trace (first `take` steps).
fn trace_stats(x: &[f32], n: usize, len: usize, take: usize) -> (Vec<f64>, Vec<f64>) {
    let mut mean = vec![0.0; take];
    let mut var = vec![0.0; take];
    for t in 0..take {
        let m = (0..n).map(|e| x[e * len + t] as f64).sum::<f64>() / n as f64;
        let v = (0..n)
            .map(|e| (x[e * len + t] as f64 - m).powi(2))
            .sum::<f64>()
            / n as f64;
        mean[t] = m;
        var[t] = v;
    }
    (mean, var)
}

fn short_joint(name: &str) -> String {
    name.trim_end_matches("_joint").to_string()
}

// ------------------------------------------------------------------------------------------
// The report
// ------------------------------------------------------------------------------------------

/// What was written: report.md's text and the figure files.
pub struct Report {
    /// report.md.
    pub markdown: String,
    /// Figure file names (in the report folder).
    pub figures: Vec<String>,
}

struct Writer<'a> {
    dir: &'a Path,
    md: String,
    figures: Vec<String>,
}

impl Writer<'_> {
    fn figure(&mut self, file: &str, caption: &str) {
        self.figures.push(file.to_string());
        let _ = writeln!(self.md, "\n![{caption}]({file})\n");
    }
    fn path(&self, file: &str) -> PathBuf {
        self.dir.join(file)
    }
}

/// Builds the report of `inputs` into `dir` (which exists and is empty).
fn build(dir: &Path, inputs: &[Input], runs: &[RunCurve]) -> Result<Report, String> {
    let mut w = Writer {
        dir,
        md: String::new(),
        figures: Vec::new(),
    };
    let _ = writeln!(
        w.md,
        "{REPORT_TITLE}: the results of *Learning to Recover* (Sec. IV), re-measured\n"
    );
    let _ = writeln!(
        w.md,
        "Every number under \"ours\" was measured by `uprise eval` on the folders below; every number under \"paper\" is quoted from the paper (Deng et al., *Learning to Recover: Dynamic Reward Shaping with Wheel-Leg Coordination for Fallen Robots*), with its table or figure. The paper's numbers come from Isaac Sim with its own robots' training; ours from this repository's simulator and policies, so the comparison is of outcomes, not a reproduction check. Intervals are Wilson 95% score intervals.\n"
    );
    let _ = writeln!(w.md, "## Inputs\n");
    let _ = writeln!(w.md, "| name | folder | robot | strategy | wheels | training seed | terrain | episodes | policy (iteration) | episode (s) | pushes | training settings off the defaults |");
    let _ = writeln!(
        w.md,
        "|---|---|---|---|---|---:|---|---:|---|---:|---:|---|"
    );
    for i in inputs {
        let m = &i.res.metrics;
        let _ = writeln!(
            w.md,
            "| {} | `{}` | {} | {} | {} | {} | {}{} | {} | `{}` ({}) | {:.2} | {} | {} |",
            i.desc,
            i.res.dir.display(),
            m.robot,
            m.label,
            m.wheels,
            seed_cell(i.seed),
            m.terrain,
            if m.terrain != "flat" {
                format!(" (difficulty {})", m.difficulty)
            } else {
                String::new()
            },
            m.episodes,
            m.policy,
            m.policy_iteration,
            m.recovery_steps as f64 * m.control_dt,
            m.pushes.as_ref().map(|p| p.spec.count).unwrap_or(0),
            settings_off_defaults(Path::new(&m.policy))
        );
    }
    if inputs.is_empty() {
        let _ = writeln!(
            w.md,
            "\n(no results folders given: only training curves below)"
        );
    }
    let flat: Vec<&Input> = inputs
        .iter()
        .filter(|i| i.res.metrics.criterion == "flat")
        .collect();
    let mut robots: Vec<String> = Vec::new();
    for i in &flat {
        if !robots.contains(&i.res.metrics.robot) {
            robots.push(i.res.metrics.robot.clone());
        }
    }

    // --- 1. success rates --------------------------------------------------------------------
    let _ = writeln!(
        w.md,
        "\n## 1. Success rate on flat ground (Table \"Comparison of Recovery Success Rates\")\n"
    );
    let _ = writeln!(w.md, "Criterion (Sec. IV-B): at the final step base height above the robot's success height, every leg joint within {} rad of its default, every leg joint slower than {} rad/s.\n",
        flat.first().map(|i| i.res.metrics.success_config.joint_deviation).unwrap_or(0.5),
        flat.first().map(|i| i.res.metrics.success_config.joint_speed).unwrap_or(0.1));
    let _ = writeln!(w.md, "| results | robot | strategy | wheels | episodes | ours: success % | 95% interval | paper: success % (2048 falls) |");
    let _ = writeln!(w.md, "|---|---|---|---|---:|---:|---|---:|");
    for i in &flat {
        let m = &i.res.metrics;
        let paper = PAPER_SUCCESS
            .iter()
            .find(|p| Some(p.0) == paper_robot(&m.robot) && p.1 == m.label && m.wheels == "active")
            .map(|p| format!("{:.1}", p.2))
            .unwrap_or_else(|| "-".into());
        let _ = writeln!(
            w.md,
            "| {} | {} | {} | {} | {} | {} | {}..{} | {} |",
            i.desc,
            robot_title(&m.robot),
            m.label,
            m.wheels,
            m.episodes,
            pct(m.success_rate),
            pct(m.success_ci95[0]),
            pct(m.success_ci95[1]),
            paper
        );
    }
    // The published rows no results folder covers, for reference.
    for (robot, label, rate) in PAPER_SUCCESS {
        let covered = flat.iter().any(|i| {
            paper_robot(&i.res.metrics.robot) == Some(robot)
                && i.res.metrics.label == label
                && i.res.metrics.wheels == "active"
        });
        if !covered {
            let _ = writeln!(
                w.md,
                "| (paper only) | {} | {label} | active | (not evaluated) | - | - | {rate:.1} |",
                robot_title(robot)
            );
        }
    }
    for r in &robots {
        let of = |label: &str| of_kind(&flat, r, label, "active");
        // Every ED result against every baseline of its seed (one baseline may serve several
        // ED results, one ED result several baselines), so no pair depends on the order the
        // folders came in; one of each with no seed in common still pair.
        let (eds, bases) = (of("ED"), of("baseline"));
        let pairs: Vec<(&Input, &Input)> = match (&eds[..], &bases[..]) {
            ([ed], [b]) => vec![(*ed, *b)],
            _ => eds
                .iter()
                .flat_map(|ed| {
                    bases
                        .iter()
                        .filter(|b| ed.seed.is_some() && b.seed == ed.seed)
                        .map(|b| (*ed, *b))
                })
                .collect(),
        };
        if pairs.is_empty() {
            continue;
        }
        let paper = match paper_robot(r) {
            Some("kyon") => "+2.7",
            Some("go2w") => "+3.7",
            _ => "-",
        };
        let diffs: Vec<f64> = pairs
            .iter()
            .map(|(ed, base)| 100.0 * (ed.res.metrics.success_rate - base.res.metrics.success_rate))
            .collect();
        let ours = if let ([d], [(ed, base)]) = (&diffs[..], &pairs[..]) {
            format!(
                "{d:+.1} percentage points ({} against {})",
                ed.desc, base.desc
            )
        } else {
            let each: Vec<String> = pairs
                .iter()
                .zip(&diffs)
                .map(|((ed, base), d)| format!("{d:+.1} ({} against {})", ed.desc, base.desc))
                .collect();
            let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
            format!("{} percentage points, mean {mean:+.1}", each.join(", "))
        };
        let _ = writeln!(
            w.md,
            "\n{}: ED minus baseline, ours {ours}, paper {paper} (Sec. IV-B, IV-C).",
            robot_title(r)
        );
    }
    if !flat.is_empty() {
        let cats: Vec<String> = flat.iter().map(|i| i.desc.clone()).collect();
        let ours: Vec<f64> = flat
            .iter()
            .map(|i| 100.0 * i.res.metrics.success_rate)
            .collect();
        let err: Vec<(f64, f64)> = flat
            .iter()
            .map(|i| {
                let ci = i.res.metrics.success_ci95;
                (100.0 * ci[0], 100.0 * ci[1])
            })
            .collect();
        let paper: Vec<f64> = flat
            .iter()
            .map(|i| {
                let m = &i.res.metrics;
                PAPER_SUCCESS
                    .iter()
                    .find(|p| {
                        Some(p.0) == paper_robot(&m.robot) && p.1 == m.label && m.wheels == "active"
                    })
                    .map(|p| p.2)
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let mut series = vec![("ours (line: 95% interval)".to_string(), ours, Some(err))];
        if paper.iter().any(|p| p.is_finite()) {
            series.push(("paper".to_string(), paper, None));
        }
        bar_chart(
            &w.path("success.png"),
            &Bars {
                title: "Success rate on flat ground".into(),
                y_desc: "success (%)".into(),
                categories: cats,
                series,
                marks: vec![],
            },
        )?;
        w.figure(
            "success.png",
            "Success rate per results folder, with the paper's where it gives one",
        );
    } else {
        let _ = writeln!(w.md, "\n(no flat-ground results given)");
    }

    // --- 2. torque, wheels active vs fixed ---------------------------------------------------
    let _ = writeln!(w.md, "\n## 2. Mean joint torque, wheels active vs fixed (Table \"Comparison of Average Joint Torque\"; Figs. \"torque\", \"torqueunitree\")\n");
    let _ = writeln!(w.md, "Mean over episodes of each episode's mean |torque| over the leg joints and control steps (legs only; sampled at the control rate).\n");
    let _ = writeln!(w.md, "Results of the same training seed are paired (without pushes); with several pairs, the last row gives the means.\n");
    let _ = writeln!(w.md, "| robot | strategy | results (training seed) | ours: active (N m) | ours: fixed (N m) | ours: reduction % | paper: active | paper: fixed | paper: reduction % |");
    let _ = writeln!(w.md, "|---|---|---|---:|---:|---:|---:|---:|---:|");
    let reduction = |a: f64, f: f64| (f > 0.0).then(|| 100.0 * (f - a) / f);
    for r in &robots {
        for label in ["ED", "baseline"] {
            let pairs = pair_by_seed(
                &of_kind(&flat, r, label, "active"),
                &of_kind(&flat, r, label, "fixed"),
            );
            let p = PAPER_TORQUE
                .iter()
                .find(|p| Some(p.0) == paper_robot(r) && label == "ED");
            let paper = [
                p.map(|p| num(p.1, 3)).unwrap_or("-".into()),
                p.map(|p| num(p.2, 3)).unwrap_or("-".into()),
                p.map(|p| num(p.3, 2)).unwrap_or("-".into()),
            ]
            .join(" | ");
            let torque = |i: Option<&Input>| i.map(|i| i.res.metrics.mean_abs_torque);
            let mut complete = Vec::new();
            for (a, f) in &pairs {
                let (ta, tf) = (torque(*a), torque(*f));
                let red = match (ta, tf) {
                    (Some(a), Some(f)) => reduction(a, f),
                    _ => None,
                };
                if let (Some(a), Some(f), Some(red)) = (ta, tf, red) {
                    complete.push((a, f, red));
                }
                let seeds = pair_names(&[*a, *f]);
                let _ = writeln!(
                    w.md,
                    "| {} | {label} | {seeds} | {} | {} | {} | {paper} |",
                    robot_title(r),
                    opt_num(ta, 3),
                    opt_num(tf, 3),
                    red.map(|x| num(x, 2)).unwrap_or("- (needs both)".into()),
                );
            }
            if complete.len() > 1 {
                let n = complete.len() as f64;
                let ma = complete.iter().map(|c| c.0).sum::<f64>() / n;
                let mf = complete.iter().map(|c| c.1).sum::<f64>() / n;
                let (lo, hi) = complete
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
                        (lo.min(c.2), hi.max(c.2))
                    });
                let _ = writeln!(
                    w.md,
                    "| {} | {label} | mean of {} pairs | {} | {} | {} (pairs {}..{}) | {paper} |",
                    robot_title(r),
                    complete.len(),
                    num(ma, 3),
                    num(mf, 3),
                    reduction(ma, mf).map(|x| num(x, 2)).unwrap_or("-".into()),
                    num(lo, 2),
                    num(hi, 2),
                );
            }
        }
    }
    for (robot, active, fixed, reduction, _) in PAPER_TORQUE {
        // As the rows above read them: without pushes.
        let covered = robots.iter().any(|r| {
            paper_robot(r) == Some(robot)
                && ["active", "fixed"]
                    .iter()
                    .any(|w| !of_kind(&flat, r, "ED", w).is_empty())
        });
        if !covered {
            let _ = writeln!(
                w.md,
                "| {} | ED | - | (not evaluated) | - | - | {active:.3} | {fixed:.3} | {reduction:.2} |",
                robot_title(robot)
            );
        }
    }
    let _ = writeln!(w.md, "\nThe paper's torque table is for its ED policies (KYON, table \"Max Torque: 132\"; Go2-W, \"Max Torque: 23.7\").");
    for r in &robots {
        let group: Vec<&&Input> = flat.iter().filter(|i| &i.res.metrics.robot == r).collect();
        let joints: Vec<String> = group[0]
            .res
            .metrics
            .joints
            .iter()
            .map(|j| short_joint(&j.name))
            .collect();
        let series = group
            .iter()
            .filter(|i| i.res.metrics.joints.len() == joints.len())
            .map(|i| {
                let js = &i.res.metrics.joints;
                (
                    i.desc.clone(),
                    js.iter().map(|j| j.mean_abs_torque_mean).collect(),
                    pm(
                        &js.iter()
                            .map(|j| j.mean_abs_torque_mean)
                            .collect::<Vec<_>>(),
                        &js.iter().map(|j| j.mean_abs_torque_std).collect::<Vec<_>>(),
                    ),
                )
            })
            .collect();
        let file = format!("torque_{}.png", sanitize(r));
        bar_chart(
            &w.path(&file),
            &Bars {
                title: format!(
                    "{}: mean |torque| per joint (bar: std over episodes)",
                    robot_title(r)
                ),
                y_desc: "mean |torque| (N m)".into(),
                categories: joints,
                series,
                marks: vec![],
            },
        )?;
        w.figure(
            &file,
            &format!(
                "{}: mean |torque| per leg joint, each results folder",
                robot_title(r)
            ),
        );
    }

    // --- 3. base height --------------------------------------------------------------------------
    let _ = writeln!(
        w.md,
        "\n## 3. Base height over the episode (Fig. \"height\")\n"
    );
    let _ = writeln!(w.md, "Paper (KYON, 2048 episodes): both modes reach the 0.42 m target within 0.7 s; the fixed-wheel (pure legged) group fluctuates more, variance 0.102 at t = 1 s; the wheel-leg group has lower variance in both phases.\n");
    if flat.is_empty() {
        let _ = writeln!(w.md, "(no flat-ground results given)");
    }
    for r in &robots {
        let group: Vec<&&Input> = flat.iter().filter(|i| &i.res.metrics.robot == r).collect();
        // A header per robot: a figure between two tables ends the first.
        let _ = writeln!(w.md, "| results | mean at 0.7 s (m) | variance at 1 s (m^2) | variance over 0.7..1.5 s (mean, m^2) | first time the mean passes the success height (s) | final mean (m) |");
        let _ = writeln!(w.md, "|---|---:|---:|---:|---:|---:|");
        let mut series = Vec::new();
        for i in &group {
            let m = &i.res.metrics;
            let len = m.total_steps + 1;
            let take = m.recovery_steps + 1;
            let (mean, var) = trace_stats(&i.res.base_height, m.episodes, len, take);
            let t: Vec<f64> = (0..take).map(|k| k as f64 * m.control_dt).collect();
            let at = |s: f64| {
                let k = (s / m.control_dt).round() as usize;
                (k < take).then_some(k)
            };
            let phase: Vec<f64> = (0..take)
                .filter(|&k| t[k] >= 0.7 && t[k] <= 1.5)
                .map(|k| var[k])
                .collect();
            let pass = mean
                .iter()
                .position(|&h| h > m.success_height)
                .map(|k| t[k]);
            let _ = writeln!(
                w.md,
                "| {} | {} | {} | {} | {} | {} |",
                i.desc,
                opt_num(at(0.7).map(|k| mean[k]), 3),
                opt_num(at(1.0).map(|k| var[k]), 4),
                if phase.is_empty() {
                    "-".into()
                } else {
                    num(phase.iter().sum::<f64>() / phase.len() as f64, 4)
                },
                opt_num(pass, 2),
                num(mean[take - 1], 3)
            );
            let std: Vec<f64> = var.iter().map(|v| v.sqrt()).collect();
            series.push((i.desc.clone(), t, mean, std));
        }
        let sh = group[0].res.metrics.success_height;
        let file = format!("height_{}.png", sanitize(r));
        band_chart(
            &w.path(&file),
            &Bands {
                title: format!("{}: base height, mean +- std over episodes", robot_title(r)),
                x_desc: "time (s)".into(),
                y_desc: "base height (m)".into(),
                series,
                hlines: vec![(format!("success height {sh} m"), sh)],
                vlines: vec![],
            },
        )?;
        w.figure(
            &file,
            &format!("{}: base height over the recovery phase", robot_title(r)),
        );
    }

    // --- 4. joint speed and torque against the limits ----------------------------------------------
    let _ = writeln!(w.md, "\n## 4. Per-joint peak speed and torque against the limits (Figs. \"maxvel\", \"meantorque\")\n");
    let _ = writeln!(w.md, "Per episode and leg joint, the peak |speed| and peak |torque| over the recovery phase (sampled at the control rate); mean +- std over episodes. Limits from the URDF; torques are clamped at the effort limit, so \"saturated\" counts episodes that reached it. Paper: commands stay within the URDFs' velocity limits (KYON 7.6 rad/s, Go2-W 20.3 rad/s); Go2-W joints peak at 23.7 N m, its calf (KFE) at 35.55 N m; KYON's joints at 185 N m; all within the joint ranges.\n");
    if flat.is_empty() {
        let _ = writeln!(w.md, "(no flat-ground results given)");
    } else {
        let _ = writeln!(w.md, "| results | fastest joint: peak speed mean +- std (rad/s) | its limit | speed violations (episode x joint) | strongest joint: peak torque mean +- std (N m) | its limit | saturated (episode x joint) | paper: velocity limit checked |");
        let _ = writeln!(w.md, "|---|---|---:|---:|---|---:|---:|---:|");
    }
    for i in &flat {
        let m = &i.res.metrics;
        let fastest = m
            .joints
            .iter()
            .max_by(|a, b| a.peak_speed_mean.total_cmp(&b.peak_speed_mean));
        let strongest = m
            .joints
            .iter()
            .max_by(|a, b| a.peak_torque_mean.total_cmp(&b.peak_torque_mean));
        let paper = PAPER_VEL_LIMIT
            .iter()
            .find(|p| Some(p.0) == paper_robot(&m.robot))
            .map(|p| num(p.1, 1))
            .unwrap_or("-".into());
        if let (Some(f), Some(s)) = (fastest, strongest) {
            let _ = writeln!(
                w.md,
                "| {} | {} {} +- {} | {} | {} | {} {} +- {} | {} | {} | {} |",
                i.desc,
                short_joint(&f.name),
                num(f.peak_speed_mean, 2),
                num(f.peak_speed_std, 2),
                opt_num(f.velocity_limit, 1),
                m.speed_violations,
                short_joint(&s.name),
                num(s.peak_torque_mean, 2),
                num(s.peak_torque_std, 2),
                opt_num(s.effort_limit, 1),
                m.torque_saturations,
                paper
            );
        }
    }
    for r in &robots {
        let group: Vec<&&Input> = flat.iter().filter(|i| &i.res.metrics.robot == r).collect();
        let js = &group[0].res.metrics.joints;
        let joints: Vec<String> = js.iter().map(|j| short_joint(&j.name)).collect();
        let same: Vec<&&&Input> = group
            .iter()
            .filter(|i| i.res.metrics.joints.len() == joints.len())
            .collect();
        // (file stem, quantity, unit, limit name, mean, std, limit) per figure.
        type Pick = fn(&JointStats) -> f64;
        type Limit = fn(&JointStats) -> Option<f64>;
        let figures: [(&str, &str, &str, &str, Pick, Pick, Limit); 2] = [
            (
                "joint_speed",
                "speed",
                "rad/s",
                "velocity",
                |j| j.peak_speed_mean,
                |j| j.peak_speed_std,
                |j| j.velocity_limit,
            ),
            (
                "joint_torque",
                "torque",
                "N m",
                "effort",
                |j| j.peak_torque_mean,
                |j| j.peak_torque_std,
                |j| j.effort_limit,
            ),
        ];
        for (stem, what, unit, limit, mean, std, lim) in figures {
            let series = same
                .iter()
                .map(|i| {
                    let js = &i.res.metrics.joints;
                    let m: Vec<f64> = js.iter().map(mean).collect();
                    let sd: Vec<f64> = js.iter().map(std).collect();
                    (i.desc.clone(), m.clone(), pm(&m, &sd))
                })
                .collect();
            let file = format!("{stem}_{}.png", sanitize(r));
            bar_chart(
                &w.path(&file),
                &Bars {
                    title: format!(
                        "{}: peak joint {what} per episode, mean +- std",
                        robot_title(r)
                    ),
                    y_desc: format!("peak |{what}| ({unit})"),
                    categories: joints.clone(),
                    series,
                    marks: vec![(
                        format!("{limit} limit (URDF)"),
                        js.iter().map(lim).collect(),
                    )],
                },
            )?;
            w.figure(
                &file,
                &format!(
                    "{}: per-joint peak {what} against the {limit} limit",
                    robot_title(r)
                ),
            );
        }
    }

    // --- 5. PCA -------------------------------------------------------------------------------------
    let _ = writeln!(w.md, "\n## 5. PCA of the action sequences (Fig. \"pca\")\n");
    let _ = writeln!(w.md, "Each episode's mean actions over the recovery phase, flattened (steps x actions), one sample per episode; PCA by subspace iteration (the leading two eigenpairs), variances normalised by n - 1. \"own\": PCA of that folder alone (the paper's per-policy figures); \"joint\": the variance of its projections on the PCs fitted to all folders of the robot together (the scatter). Paper (KYON, 2048 episodes): ED PC1 20.91, PC2 9.72; baseline PC1 17.33, PC2 5.22.\n");
    if flat.is_empty() {
        let _ = writeln!(w.md, "(no flat-ground results given)");
    }
    for r in &robots {
        // Pushed folders repeat their flat twin's falls and add pushes: not the recovery's
        // actions alone.
        let group: Vec<&&Input> = flat
            .iter()
            .filter(|i| {
                let m = &i.res.metrics;
                &m.robot == r && m.episodes >= 2 && !pushed(m)
            })
            .collect();
        if group.is_empty() {
            continue;
        }
        // One action count per PCA: the most common, the larger on a tie (fixed wheels have
        // fewer actions; the paper's PCA is of driven ones).
        let dims: Vec<usize> = group.iter().map(|i| i.res.action_len).collect();
        let dim = *dims
            .iter()
            .max_by_key(|d| (dims.iter().filter(|x| x == d).count(), **d))
            .unwrap();
        let left_out: Vec<String> = group
            .iter()
            .filter(|i| i.res.action_len != dim)
            .map(|i| i.desc.clone())
            .collect();
        if !left_out.is_empty() {
            let _ = writeln!(
                w.md,
                "{}: left out, with another number of actions than the rest: {}.\n",
                robot_title(r),
                left_out.join(", ")
            );
        }
        let _ = writeln!(w.md, "| results | samples x dims | ours own: var PC1 | var PC2 | PC1+PC2 share of total | ours joint: var PC1 | var PC2 | paper: var PC1 | var PC2 |");
        let _ = writeln!(w.md, "|---|---|---:|---:|---:|---:|---:|---:|---:|");
        let group: Vec<&&&Input> = group.iter().filter(|i| i.res.action_len == dim).collect();
        let mut pooled: Vec<f32> = Vec::new();
        let mut counts = Vec::new();
        for i in &group {
            pooled.extend_from_slice(&i.res.actions);
            counts.push(i.res.metrics.episodes);
        }
        let total: usize = counts.iter().sum();
        let joint = Pca::fit(&pooled, total, dim, 2)?;
        let mut scatter = Vec::new();
        let mut off = 0;
        for (gi, i) in group.iter().enumerate() {
            let n = counts[gi];
            let own = Pca::fit(&i.res.actions, n, dim, 2)?;
            let proj: Vec<Vec<f64>> = (0..n)
                .map(|e| joint.project(&pooled[(off + e) * dim..(off + e + 1) * dim]))
                .collect();
            off += n;
            let var = |c: usize| {
                let m = proj.iter().map(|p| p[c]).sum::<f64>() / n as f64;
                proj.iter().map(|p| (p[c] - m).powi(2)).sum::<f64>() / (n - 1) as f64
            };
            // The paper's PCA is of KYON's policies with driven wheels.
            let m = &i.res.metrics;
            let paper = PAPER_PCA.iter().find(|p| {
                p.0 == m.label && paper_robot(&m.robot) == Some("kyon") && m.wheels == "active"
            });
            let k = own.variances.len();
            let _ = writeln!(
                w.md,
                "| {} | {} x {} | {} | {} | {} | {} | {} | {} | {} |",
                i.desc,
                n,
                dim,
                num(own.variances[0], 2),
                if k > 1 {
                    num(own.variances[1], 2)
                } else {
                    "-".into()
                },
                if k > 1 {
                    format!("{}%", pct(own.explained_ratio(0) + own.explained_ratio(1)))
                } else {
                    "-".into()
                },
                num(var(0), 2),
                if joint.variances.len() > 1 {
                    num(var(1), 2)
                } else {
                    "-".into()
                },
                paper.map(|p| num(p.1, 2)).unwrap_or("-".into()),
                paper.map(|p| num(p.2, 2)).unwrap_or("-".into()),
            );
            let pts: Vec<(f64, f64)> = proj
                .iter()
                .map(|p| (p[0], p.get(1).cloned().unwrap_or(0.0)))
                .collect();
            scatter.push((i.desc.clone(), color(gi), pts));
        }
        let file = format!("pca_{}.png", sanitize(r));
        scatter_chart(
            &w.path(&file),
            &format!(
                "{}: action sequences on the joint PC1 / PC2",
                robot_title(r)
            ),
            "PC1",
            "PC2",
            &scatter,
            None,
        )?;
        w.figure(
            &file,
            &format!(
                "{}: PCA projections of the episodes' action sequences",
                robot_title(r)
            ),
        );
    }

    // --- 6. terrains -------------------------------------------------------------------------------
    let terr: Vec<&Input> = inputs
        .iter()
        .filter(|i| i.res.metrics.criterion == "terrain")
        .collect();
    let _ = writeln!(w.md, "\n## 6. Success on non-flat terrain (Table \"Comparison of Recovery Success Rates on non-flat terrain\")\n");
    let _ = writeln!(w.md, "Criterion (Sec. IV-E): every leg joint within 0.5 rad of its default and the projected-gravity error sum_i |g_i - (0, 0, -1)_i| below 0.1 (no height or speed test). Paper (KYON, the five terrains together): ED 78.6%, baseline 61.8%.\n");
    if terr.is_empty() {
        let _ = writeln!(
            w.md,
            "(no terrain results given: `uprise eval --terrain mixed`)"
        );
    } else {
        let _ = writeln!(w.md, "| results | terrain | episodes | ours: success % | 95% interval | paper: success % (all five) |");
        let _ = writeln!(w.md, "|---|---|---:|---:|---|---:|");
        let mut kinds: Vec<String> = Vec::new();
        for i in &terr {
            let m = &i.res.metrics;
            let paper = paper_terrain(m).map(|p| num(p.1, 1)).unwrap_or("-".into());
            for t in &m.by_terrain {
                if !kinds.contains(&t.terrain) {
                    kinds.push(t.terrain.clone());
                }
                let _ = writeln!(
                    w.md,
                    "| {} | {} | {} | {} | {}..{} | |",
                    i.desc,
                    t.terrain,
                    t.episodes,
                    pct(t.success_rate),
                    pct(t.success_ci95[0]),
                    pct(t.success_ci95[1])
                );
            }
            let _ = writeln!(
                w.md,
                "| {} | **all** | {} | **{}** | {}..{} | {} |",
                i.desc,
                m.episodes,
                pct(m.success_rate),
                pct(m.success_ci95[0]),
                pct(m.success_ci95[1]),
                paper
            );
        }
        // Each terrain, then all of a folder's episodes, where the paper's figures (KYON's,
        // over the five together) stand beside ours as bars of their own.
        let mut series: Vec<BarSeries> = terr
            .iter()
            .map(|i| {
                let mut v: Vec<f64> = kinds
                    .iter()
                    .map(|k| {
                        i.res
                            .metrics
                            .by_terrain
                            .iter()
                            .find(|t| &t.terrain == k)
                            .map(|t| 100.0 * t.success_rate)
                            .unwrap_or(f64::NAN)
                    })
                    .collect();
                v.push(100.0 * i.res.metrics.success_rate);
                (i.desc.clone(), v, None)
            })
            .collect();
        let shown = |p: &(&str, f64)| {
            terr.iter()
                .any(|i| paper_terrain(&i.res.metrics) == Some(p))
        };
        for (label, v) in PAPER_TERRAIN.iter().filter(|p| shown(p)) {
            let mut vals = vec![f64::NAN; kinds.len()];
            vals.push(*v);
            series.push((format!("paper, KYON {label}"), vals, None));
        }
        let mut categories = kinds;
        categories.push("all".into());
        bar_chart(
            &w.path("terrain.png"),
            &Bars {
                title: "Success per terrain (terrain criterion)".into(),
                y_desc: "success (%)".into(),
                categories,
                series,
                marks: vec![],
            },
        )?;
        w.figure("terrain.png", "Success rate on each terrain kind");
    }

    // --- 7. pushes -----------------------------------------------------------------------------------
    let pushed: Vec<&Input> = inputs
        .iter()
        .filter(|i| i.res.metrics.pushes.is_some())
        .collect();
    let _ = writeln!(w.md, "\n## 7. Repeated pushes after standing (Sec. IV-D, Fig. \"Recovery under Repeated Perturbations\")\n");
    let _ = writeln!(w.md, "After the recovery phase, a velocity change of the base every push interval, without reset; a push counts when the success criterion held just before it, and it is recovered when the criterion holds again at the end of its interval (time to recover: from the push to the start of the final unbroken run of passing steps). Paper: real-robot tests only, no number: the policy recovered after each manual push, and re-recovered after an unstable first attempt.\n");
    if pushed.is_empty() {
        let _ = writeln!(
            w.md,
            "(no push results given: `uprise eval --pushes 3 --push-speed 1.0 --push-interval 2`)"
        );
    }
    if !pushed.is_empty() {
        let _ = writeln!(w.md, "| results | pushes x speed (m/s), spin (rad/s), interval (s) | applied | standing before | recovered | ours: recovered % | 95% interval | time to recover: mean / median (s) |");
        let _ = writeln!(w.md, "|---|---|---:|---:|---:|---:|---|---|");
    }
    for i in &pushed {
        let m = &i.res.metrics;
        let p = m.pushes.as_ref().expect("filtered");
        let _ = writeln!(
            w.md,
            "| {} | {} x {}, {}, {} | {} | {} | {} | {} | {} | {} / {} |",
            i.desc,
            p.spec.count,
            p.spec.speed,
            p.spec.spin,
            p.spec.interval_s,
            p.applied,
            p.standing_before,
            p.recovered,
            p.recovered_fraction.map(pct).unwrap_or("-".into()),
            if p.standing_before > 0 {
                format!("{}..{}", pct(p.recovered_ci95[0]), pct(p.recovered_ci95[1]))
            } else {
                "- (it never stood before a push)".into()
            },
            opt_num(p.time_to_recover_mean, 2),
            opt_num(p.time_to_recover_median, 2)
        );
    }
    // Per push index, among pushes that found it standing: recovered / standing.
    for i in &pushed {
        let Some(t) = &i.res.pushes else { continue };
        let (idx, standing, rec) = (t.num("push"), t.num("standing_before"), t.num("recovered"));
        let count = i
            .res
            .metrics
            .pushes
            .as_ref()
            .map(|p| p.spec.count)
            .unwrap_or(0);
        let parts: Vec<String> = (0..count)
            .map(|j| {
                let mine = |v: &[f64]| {
                    (0..idx.len())
                        .filter(|&r| idx[r] == j as f64 && standing[r] == 1.0 && v[r] == 1.0)
                        .count()
                };
                format!("push {}: {} of {}", j + 1, mine(&rec), mine(&standing))
            })
            .collect();
        let _ = writeln!(
            w.md,
            "\n{}, recovered after each push (of those standing before it): {}.",
            i.desc,
            parts.join(", ")
        );
    }
    for i in &pushed {
        let m = &i.res.metrics;
        let p = m.pushes.as_ref().expect("filtered");
        let len = m.total_steps + 1;
        let (mean, var) = trace_stats(&i.res.base_height, m.episodes, len, len);
        let t: Vec<f64> = (0..len).map(|s| s as f64 * m.control_dt).collect();
        let pushes_at: Vec<f64> = (0..p.spec.count)
            .map(|j| {
                (m.recovery_steps as f64 + j as f64 * (p.spec.interval_s / m.control_dt).round())
                    * m.control_dt
            })
            .collect();
        let file = format!("pushes_{}.png", i.tag);
        band_chart(
            &w.path(&file),
            &Bands {
                title: format!("{}: base height with pushes (vertical lines)", i.desc),
                x_desc: "time (s)".into(),
                y_desc: "base height (m)".into(),
                series: vec![(
                    i.desc.clone(),
                    t,
                    mean,
                    var.iter().map(|v| v.sqrt()).collect(),
                )],
                hlines: vec![(
                    format!("success height {} m", m.success_height),
                    m.success_height,
                )],
                vlines: pushes_at,
            },
        )?;
        w.figure(
            &file,
            &format!("{}: base height through the pushes", i.desc),
        );
    }

    // --- 8. failure gallery --------------------------------------------------------------------------
    let _ = writeln!(
        w.md,
        "\n## 8. Failure gallery: how the failed episodes started\n"
    );
    let _ = writeln!(w.md, "Initial state of each episode after the fall: the base orientation as a tilt map (centre: upright, rim: upside down at 180 deg; +x: nose down, +y: left side down, from the projected gravity) and each leg's joint deviation from the default pose. Paper (Sec. IV-B, Fig. \"compare\"): the baseline's failures mostly started with the front legs' joints little randomised (near their default).\n");
    if inputs.is_empty() {
        let _ = writeln!(w.md, "(no results folders given)");
    }
    for i in inputs {
        let m = &i.res.metrics;
        let e = &i.res.episodes;
        let success = e.num("success");
        let fails = success.iter().filter(|&&s| s == 0.0).count();
        let _ = writeln!(w.md, "### {}: {} of {} failed\n", i.desc, fails, m.episodes);
        let _ = writeln!(
            w.md,
            "| initial orientation | episodes | failed | failed % |"
        );
        let _ = writeln!(w.md, "|---|---:|---:|---:|");
        for o in &m.by_orientation {
            if o.episodes > 0 {
                let _ = writeln!(
                    w.md,
                    "| {} | {} | {} | {} |",
                    o.orientation,
                    o.episodes,
                    o.failures,
                    pct(o.failures as f64 / o.episodes as f64)
                );
            }
        }
        let _ = writeln!(w.md, "\n| leg | mean initial deviation, failed (rad) | succeeded (rad) | on the ground at start, failed % | succeeded % |");
        let _ = writeln!(w.md, "|---|---:|---:|---:|---:|");
        for l in &m.legs {
            let dev = e.num(&format!("init_dev_{l}"));
            let gr = e.num(&format!("init_ground_{l}"));
            let avg = |x: &[f64], want: f64| {
                let v: Vec<f64> = x
                    .iter()
                    .zip(&success)
                    .filter(|(_, s)| **s == want)
                    .map(|(d, _)| *d)
                    .collect();
                if v.is_empty() {
                    f64::NAN
                } else {
                    v.iter().sum::<f64>() / v.len() as f64
                }
            };
            let _ = writeln!(
                w.md,
                "| {l} | {} | {} | {} | {} |",
                num(avg(&dev, 0.0), 3),
                num(avg(&dev, 1.0), 3),
                num(100.0 * avg(&gr, 0.0), 1),
                num(100.0 * avg(&gr, 1.0), 1)
            );
        }
        if fails > 0 {
            let _ = writeln!(w.md, "\nFirst failed episodes (of {fails}):\n");
            let mut header = String::from("| episode | terrain | orientation | projected gravity | final height (m) | max joint dev (rad) | final joint speed (rad/s) | leg action change, last second |");
            let mut rule = String::from("|---:|---|---|---|---:|---:|---:|---:|");
            for l in &m.legs {
                header.push_str(&format!(" dev {l} |"));
                rule.push_str("---:|");
            }
            let _ = writeln!(w.md, "{header}\n{rule}");
            let ep = e.text("episode");
            let terrain = e.text("terrain");
            let orient = e.text("init_orientation");
            let (gx, gy, gz) = (e.num("init_gx"), e.num("init_gy"), e.num("init_gz"));
            let (fh, fd, fs) = (
                e.num("final_height"),
                e.num("max_joint_dev"),
                e.num("final_joint_speed"),
            );
            // Older results folders have no such column: shown as "-".
            let change = e.num("final_action_change");
            let devs: Vec<Vec<f64>> = m
                .legs
                .iter()
                .map(|l| e.num(&format!("init_dev_{l}")))
                .collect();
            for k in (0..success.len()).filter(|&k| success[k] == 0.0).take(12) {
                let mut row = format!(
                    "| {} | {} | {} | ({:.2}, {:.2}, {:.2}) | {:.3} | {:.3} | {:.3} | {} |",
                    ep[k],
                    terrain[k],
                    orient[k],
                    gx[k],
                    gy[k],
                    gz[k],
                    fh[k],
                    fd[k],
                    fs[k],
                    num(change.get(k).copied().unwrap_or(f64::NAN), 3)
                );
                for d in &devs {
                    row.push_str(&format!(" {:.2} |", d[k]));
                }
                let _ = writeln!(w.md, "{row}");
            }
        }
        let (gx, gy, gz) = (e.num("init_gx"), e.num("init_gy"), e.num("init_gz"));
        let tilt_map = |k: usize| {
            let tilt = (-gz[k]).clamp(-1.0, 1.0).acos().to_degrees();
            let az = gy[k].atan2(gx[k]);
            (tilt * az.cos(), tilt * az.sin())
        };
        let ok: Vec<(f64, f64)> = (0..success.len())
            .filter(|&k| success[k] == 1.0)
            .map(tilt_map)
            .collect();
        let bad: Vec<(f64, f64)> = (0..success.len())
            .filter(|&k| success[k] == 0.0)
            .map(tilt_map)
            .collect();
        let file = format!("failures_{}.png", i.tag);
        scatter_chart(
            &w.path(&file),
            &format!("{}: initial orientation of each episode", i.desc),
            "tilt x cos(azimuth) (deg): + nose down",
            "tilt x sin(azimuth) (deg): + left side down",
            &[
                (format!("recovered ({})", ok.len()), color(0), ok),
                (format!("failed ({})", bad.len()), color(1), bad),
            ],
            Some(185.0),
        )?;
        w.figure(
            &file,
            &format!("{}: initial orientations, recovered vs failed", i.desc),
        );
    }

    // --- training curves -----------------------------------------------------------------------------
    if !runs.is_empty() {
        let _ = writeln!(w.md, "\n## Training curves\n");
        let _ = writeln!(w.md, "Success rate per iteration, from each run's metrics.csv: of the (stochastic, randomised) training episodes, and of the deterministic policy on the same fresh falls every `eval_every` iterations (the paper's measure; sampled actions rarely hold the joints still enough for its criterion).\n");
        for r in runs {
            let it = r.table.num("iteration");
            let sr = r.table.num("success_rate");
            if it.is_empty() || sr.is_empty() {
                let _ = writeln!(
                    w.md,
                    "`{}`: metrics.csv lacks iteration/success_rate columns",
                    r.dir.display()
                );
                continue;
            }
            let pts: Vec<(f64, f64)> = it
                .iter()
                .zip(&sr)
                .filter(|(_, s)| s.is_finite())
                .map(|(i, s)| (*i, 100.0 * s))
                .collect();
            let (t, m): (Vec<f64>, Vec<f64>) = pts.iter().cloned().unzip();
            let zero = vec![0.0; t.len()];
            let last = m.last().cloned().unwrap_or(f64::NAN);
            let mut series = vec![("training episodes".to_string(), t, m, zero)];
            let (et, em): (Vec<f64>, Vec<f64>) = it
                .iter()
                .zip(r.table.num("eval_success"))
                .filter(|(_, s)| s.is_finite())
                .map(|(i, s)| (*i, 100.0 * s))
                .unzip();
            let eval_note = match em.iter().cloned().reduce(f64::max) {
                Some(best) => {
                    // The last of equal bests, as the trainer's `policy_best` keeps it.
                    let at = et[em.iter().rposition(|x| *x == best).unwrap_or(0)];
                    format!(
                        ", deterministic policy last {}%, best {}% (iteration {at})",
                        num(*em.last().unwrap_or(&f64::NAN), 1),
                        num(best, 1)
                    )
                }
                None => String::new(),
            };
            if !em.is_empty() {
                let zero = vec![0.0; et.len()];
                series.push(("deterministic policy".into(), et, em, zero));
            }
            let _ = writeln!(
                w.md,
                "`{}`: {} iterations logged, last training success rate {}%{eval_note}.",
                r.dir.display(),
                it.len(),
                num(last, 1)
            );
            let file = format!("training_{}.png", r.tag);
            band_chart(
                &w.path(&file),
                &Bands {
                    title: format!("{}: training success rate", r.tag),
                    x_desc: "iteration".into(),
                    y_desc: "success (%)".into(),
                    series,
                    hlines: vec![],
                    vlines: vec![],
                },
            )?;
            w.figure(
                &file,
                &format!("{}: success rate per training iteration", r.tag),
            );
        }
    }
    Ok(Report {
        markdown: w.md,
        figures: w.figures,
    })
}

/// Runs `uprise report`; returns the report folder.
pub fn run(args: ReportArgs) -> Result<PathBuf, Box<dyn std::error::Error>> {
    // With --eval, the given folders are read first, so a bad one fails before any
    // evaluation runs (without it they are read once, below).
    if !args.eval.is_empty() {
        load_inputs(&args.inputs)?;
    }
    let out = args.out.clone();
    if out.exists() && !out.join("report.md").exists() {
        return Err(format!(
            "{} exists and is not a report folder: choose another --out",
            out.display()
        )
        .into());
    }
    if out.exists() {
        // An old report is replaced whole; anything else kept in it would go with it. Its
        // own files are report.md, which says it is one, and the figures it links.
        let old = std::fs::read_to_string(out.join("report.md"))
            .map_err(|e| format!("{}: {e}", out.join("report.md").display()))?;
        if !old.starts_with(REPORT_TITLE) {
            return Err(format!(
                "{}: not a report that uprise wrote, and the report would replace its folder: \
                 move it, or choose another --out",
                out.join("report.md").display()
            )
            .into());
        }
        let linked: Vec<&str> = old
            .lines()
            .filter_map(|l| l.strip_prefix("![")?.split("](").nth(1)?.strip_suffix(')'))
            .collect();
        let foreign = std::fs::read_dir(&out)
            .map_err(|e| format!("{}: {e}", out.display()))?
            .filter_map(|f| f.ok())
            .find(|f| {
                let name = f.file_name().to_string_lossy().to_string();
                !f.path().is_file() || (name != "report.md" && !linked.contains(&name.as_str()))
            });
        if let Some(f) = foreign {
            return Err(format!(
                "{}: holds {}, which a report does not write, and the report would replace the folder: move it, or choose another --out",
                out.display(),
                f.file_name().to_string_lossy()
            )
            .into());
        }
    }
    let mut paths = args.inputs.clone();
    if !args.eval.is_empty() {
        paths.extend(evaluate_policies(&args)?);
    }
    let (inputs, runs) = load_inputs(&distinct_folders(paths))?;
    let staging = crate::eval::Staging::new_replacing(&out)?;
    let t0 = std::time::Instant::now();
    let report = build(staging.path(), &inputs, &runs)?;
    staging.write("report.md", report.markdown.as_bytes())?;
    staging.commit_replacing(&out)?;
    println!(
        "report of {} and {}: {}/report.md and {} ({:.1} s)",
        crate::count_of(inputs.len(), "results folder"),
        crate::count_of(runs.len(), "run"),
        out.display(),
        crate::count_of(report.figures.len(), "figure"),
        t0.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// Keys of `uprise train`'s configuration that the policy's run set off their defaults
/// ("ppo.init_std = 0.5"), read from the `config.toml` beside the policy file, so that a
/// reader sees what else made a result. Left out: what other columns show (robot, wheels,
/// terrain, seed, ED) and the run's bookkeeping (its length, checkpoints, evaluations). "-"
/// for none; "(no config.toml)" where there is none to read.
fn settings_off_defaults(policy: &Path) -> String {
    const SHOWN: [&str; 10] = [
        "robot",
        "wheels",
        "terrain",
        "terrain_difficulty",
        "seed",
        "iterations",
        "checkpoint_every",
        "eval_every",
        "eval_episodes",
        "task.reward.episode_factor",
    ];
    let Some(path) = policy.parent().map(|d| d.join("config.toml")) else {
        return "(no config.toml)".into();
    };
    let Ok(text) = std::fs::read_to_string(&path) else {
        return "(no config.toml)".into();
    };
    // Through the config type, so that keys added since the run read as their defaults.
    let Ok(cfg) = toml::from_str::<crate::train::TrainConfig>(&text) else {
        return format!("(`{}` does not read as a training config)", path.display());
    };
    let off: Vec<String> = crate::train::changed_keys(&crate::train::TrainConfig::default(), &cfg)
        .into_iter()
        .filter(|(k, _, _)| !SHOWN.contains(&k.as_str()))
        .map(|(k, _, v)| format!("`{k} = {v}`"))
        .collect();
    if off.is_empty() {
        "-".into()
    } else {
        off.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::tests::{has_temp_folder, scratch, tiny_policy};
    use crate::eval::EvalArgs;
    use uprise_robot::WheelMode;

    /// Decodes a PNG; returns (width, height, pixel variance over all channels).
    fn png_stats(path: &Path) -> (u32, u32, f64) {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let px = &buf[..info.buffer_size()];
        let m = px.iter().map(|&b| b as f64).sum::<f64>() / px.len() as f64;
        let v = px.iter().map(|&b| (b as f64 - m).powi(2)).sum::<f64>() / px.len() as f64;
        (info.width, info.height, v)
    }

    #[test]
    fn every_figure_is_a_valid_non_blank_png_and_the_paper_is_cited() {
        let dir = scratch("report");
        let mk = |name: &str, wheels: WheelMode, ed: bool, seed: u64| {
            let p = dir.join(format!("{name}.safetensors"));
            tiny_policy(&p, "go2w", wheels, ed, seed);
            p
        };
        let ed = mk("ed", WheelMode::Active, true, 1);
        let base = mk("base", WheelMode::Active, false, 2);
        let fixed = mk("fixed", WheelMode::Fixed, true, 3);
        let eval = |policy: &Path, out: &str, edit: &dyn Fn(&mut EvalArgs)| {
            let mut a = EvalArgs::for_policy(policy);
            a.episodes = 12;
            a.batch = 6;
            a.out = Some(dir.join(out));
            edit(&mut a);
            crate::eval::run(a).unwrap()
        };
        let folders = vec![
            eval(&ed, "ed", &|a| {
                a.pushes = 2;
                a.push_interval = 0.1;
            }),
            eval(&base, "base", &|_| {}),
            eval(&fixed, "fixed", &|_| {}),
            eval(&ed, "ed-mixed", &|a| a.terrain = "mixed".into()),
            eval(&base, "base-mixed", &|a| a.terrain = "mixed".into()),
            // The same policy with every motor on a torque-speed line.
            eval(&base, "base-dc", &|a| {
                a.robot = Some(
                    concat!(
                        env!("CARGO_MANIFEST_DIR"),
                        "/../../assets/robots/dc/go2w.toml"
                    )
                    .into(),
                )
            }),
            // Without pushes, for the torque table.
            eval(&ed, "ed-flat", &|_| {}),
        ];
        // A run folder: its training curve.
        let run = dir.join("run");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(
            run.join("metrics.csv"),
            "iteration,success_rate,mean_reward,eval_success\n1,0.0,1.5,0.5\n2,0.1,2.0,0.5\n3,0.25,2.5,0.25\n",
        )
        .unwrap();
        let mut inputs = folders.clone();
        inputs.push(run);
        let out = dir.join("report");
        run_report(&inputs, &out);
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        // The run's best is the iteration policy_best holds: the last of equal bests.
        assert!(md.contains("best 50.0% (iteration 2)"), "{md}");
        let figures: Vec<String> = md
            .lines()
            .filter_map(|l| {
                l.strip_prefix("![")
                    .and_then(|r| r.split("](").nth(1))
                    .map(|f| f.trim_end_matches(')').to_string())
            })
            .collect();
        for want in [
            "success.png",
            "torque_go2w.png",
            "height_go2w.png",
            "joint_speed_go2w.png",
            "joint_torque_go2w.png",
            "pca_go2w.png",
            "terrain.png",
            "pushes_ed.png",
            "failures_ed.png",
            "failures_base-mixed.png",
            "training_run.png",
        ] {
            assert!(
                figures.iter().any(|f| f == want),
                "{want} not in report.md: {figures:?}"
            );
        }
        for f in &figures {
            let (w, h, var) = png_stats(&out.join(f));
            assert!(w >= 400 && h >= 300, "{f}: {w} x {h}");
            assert!(var > 100.0, "{f}: blank (pixel variance {var})");
        }
        // Every PNG in the folder is linked from report.md.
        let pngs = std::fs::read_dir(&out)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "png")
            })
            .count();
        assert_eq!(pngs, figures.len());
        // The paper's numbers, cited, and ours.
        for paper in [
            "97.8", "94.1", "99.1", "26.24", "15.85", "20.91", "17.33", "78.6", "61.8", "20.3",
            "0.102",
        ] {
            assert!(md.contains(paper), "paper's {paper} missing");
        }
        let ed_metrics = crate::eval::Results::load(&folders[0]).unwrap().metrics;
        assert_eq!(ed_metrics.motors, "ideal");
        let dc_metrics = crate::eval::Results::load(&folders[5]).unwrap().metrics;
        assert_eq!(dc_metrics.motors, "dc");
        // DC motors are a group of their own, with the paper's figures beside them.
        assert!(md.contains(&format!(
            "| go2w-dc baseline active | Go2-W, DC motors | baseline | active | 12 | {} | ",
            pct(dc_metrics.success_rate)
        )));
        assert!(md.contains("torque_go2w-dc.png"));
        // Every table has its header: each run of table lines starts with one, then "|---".
        let lines: Vec<&str> = md.lines().collect();
        for (k, l) in lines.iter().enumerate() {
            let starts = l.starts_with('|') && (k == 0 || !lines[k - 1].starts_with('|'));
            if starts {
                let next = lines.get(k + 1).copied().unwrap_or("");
                assert!(next.starts_with("|---"), "a table without its header: {l}");
            }
        }
        assert!(md.contains(&format!(
            "| go2w ED active | Go2-W | ED | active | 12 | {} |",
            pct(ed_metrics.success_rate)
        )));
        assert!(
            md.contains(&format!("{:.3}", ed_metrics.mean_abs_torque)),
            "our torque in the table"
        );
        // Both wheel modes given: the reduction is computed (no seeds known: one of each
        // pairs, as before seeds were read).
        let ed_row = md
            .lines()
            .find(|l| l.starts_with("| Go2-W | ED | go2w ED active / go2w ED fixed | "))
            .expect("Go2-W's ED torque row");
        assert!(!ed_row.contains("needs both"), "{ed_row}");
        // The PCA: without the pushed folder, the fixed-wheel one named as left out, and no
        // paper figures beside Go2-W's (the paper's PCA is KYON's).
        let pca = md.split("## 5. PCA").nth(1).unwrap();
        let pca = pca.split("## 6.").next().unwrap();
        assert!(
            pca.contains("left out") && pca.contains("go2w ED fixed"),
            "{pca}"
        );
        let rows: Vec<&str> = pca.lines().filter(|l| l.starts_with("| go2w")).collect();
        assert!(
            rows.iter().any(|l| l.starts_with("| go2w ED active |")),
            "{pca}"
        );
        for l in &rows {
            assert!(
                !l.starts_with("| go2w ED active pushed |"),
                "a pushed folder: {l}"
            );
            assert!(l.ends_with("| - | - |"), "a paper figure beside Go2-W: {l}");
        }
        // A second report replaces the first; a bad input leaves the old one untouched.
        run_report(&folders[..2], &out);
        let md2 = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(
            !md2.contains("terrain.png"),
            "replaced by the smaller report"
        );
        let e = super::run(report_args(&[dir.join("nope")], &out))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope"), "{e}");
        assert_eq!(std::fs::read_to_string(out.join("report.md")).unwrap(), md2);
        // A figure of the user's in the report folder is not the report's to replace.
        std::fs::write(out.join("mine.png"), b"not the report's").unwrap();
        let e = super::run(report_args(&folders[..2], &out))
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds mine.png"), "{e}");
        std::fs::remove_file(out.join("mine.png")).unwrap();
        let e = super::run(report_args(&[dir.join("ed")], &dir.join("ed")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a report folder"), "{e}");
        // A report.md of the user's, alone in its folder: not replaced.
        let theirs = dir.join("theirs");
        std::fs::create_dir_all(&theirs).unwrap();
        std::fs::write(theirs.join("report.md"), "# My report\n").unwrap();
        let e = super::run(report_args(&folders[..2], &theirs))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a report that uprise wrote"), "{e}");
        assert_eq!(
            std::fs::read_to_string(theirs.join("report.md")).unwrap(),
            "# My report\n"
        );
        std::fs::remove_dir_all(&theirs).unwrap();
        assert!(!has_temp_folder(&dir));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Policies of several seeds: the torque table pairs driven and fixed wheels by training
    /// seed (read from each run's `config.toml`) and gives the pairs' means; ED against the
    /// baseline is given per seed.
    #[test]
    fn several_seeds_pair_by_seed() {
        let dir = scratch("report-seeds");
        // (folder, wheels, ED, training seed); the baseline of seed 3 has no fixed partner.
        let runs = [
            ("ed-s1", WheelMode::Active, true, 1),
            ("ed-fixed-s3", WheelMode::Fixed, true, 3),
            ("ed-s3", WheelMode::Active, true, 3),
            ("ed-fixed-s1", WheelMode::Fixed, true, 1),
            ("base-s3", WheelMode::Active, false, 3),
            ("base-s1", WheelMode::Active, false, 1),
        ];
        let mut folders = Vec::new();
        let mut metrics = std::collections::HashMap::new();
        for (k, (name, wheels, ed, seed)) in runs.into_iter().enumerate() {
            let run = dir.join("runs").join(name);
            std::fs::create_dir_all(&run).unwrap();
            let policy = run.join("policy.safetensors");
            tiny_policy(&policy, "go2w", wheels, ed, 10 + k as u64);
            std::fs::write(
                run.join("config.toml"),
                format!("seed = {seed}\nrobot = \"go2w\"\n"),
            )
            .unwrap();
            let mut a = EvalArgs::for_policy(&policy);
            a.episodes = 6;
            a.batch = 6;
            a.out = Some(dir.join(name));
            let out = crate::eval::run(a).unwrap();
            let m = crate::eval::Results::load(&out).unwrap().metrics;
            assert_eq!(m.training_seed, Some(seed), "{name}");
            metrics.insert(name, m);
            folders.push(out);
        }
        let out = dir.join("report");
        run_report(&folders, &out);
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        // Several of a kind are told apart by their seeds, the first given too.
        let descs: std::collections::HashMap<&str, &str> = [
            ("ed-s1", "go2w ED active seed 1"),
            ("ed-s3", "go2w ED active seed 3"),
            ("ed-fixed-s3", "go2w ED fixed seed 3"),
            ("ed-fixed-s1", "go2w ED fixed seed 1"),
            ("base-s3", "go2w baseline active seed 3"),
            ("base-s1", "go2w baseline active seed 1"),
        ]
        .into();
        let t = |name: &str| num(metrics[name].mean_abs_torque, 3);
        let red = |a: &str, f: &str| {
            let (a, f) = (metrics[a].mean_abs_torque, metrics[f].mean_abs_torque);
            100.0 * (f - a) / f
        };
        for (a, f) in [("ed-s1", "ed-fixed-s1"), ("ed-s3", "ed-fixed-s3")] {
            // Names that tell their seed are not told it again.
            let row = format!(
                "| Go2-W | ED | {} / {} | {} | {} | {} |",
                descs[a],
                descs[f],
                t(a),
                t(f),
                num(red(a, f), 2)
            );
            assert!(md.contains(&row), "{row} not in\n{md}");
        }
        let mean =
            |a: &str, b: &str| (metrics[a].mean_abs_torque + metrics[b].mean_abs_torque) / 2.0;
        let (ma, mf) = (mean("ed-s1", "ed-s3"), mean("ed-fixed-s1", "ed-fixed-s3"));
        let (r1, r3) = (red("ed-s1", "ed-fixed-s1"), red("ed-s3", "ed-fixed-s3"));
        let row = format!(
            "| Go2-W | ED | mean of 2 pairs | {} | {} | {} (pairs {}..{}) |",
            num(ma, 3),
            num(mf, 3),
            num(100.0 * (mf - ma) / mf, 2),
            num(r1.min(r3), 2),
            num(r1.max(r3), 2)
        );
        assert!(md.contains(&row), "{row} not in\n{md}");
        // Baselines with driven wheels only: listed per seed, nothing to pair with.
        for (name, named) in [
            ("base-s3", "go2w baseline active seed 3"),
            ("base-s1", "go2w baseline active seed 1"),
        ] {
            let row = format!("| Go2-W | baseline | {named} | {} | - |", t(name));
            assert!(md.contains(&row), "{row} not in\n{md}");
        }
        assert!(!md.contains("| Go2-W | baseline | mean of"));
        // ED against the baseline, seed by seed.
        let diff =
            |ed: &str, base: &str| 100.0 * (metrics[ed].success_rate - metrics[base].success_rate);
        let (d1, d3) = (diff("ed-s1", "base-s1"), diff("ed-s3", "base-s3"));
        let line = format!(
            "Go2-W: ED minus baseline, ours {d1:+.1} ({} against {}), {d3:+.1} ({} against {}) percentage points, mean {:+.1}",
            descs["ed-s1"],
            descs["base-s1"],
            descs["ed-s3"],
            descs["base-s3"],
            (d1 + d3) / 2.0
        );
        assert!(md.contains(&line), "{line} not in\n{md}");
        // The folders in reverse order: the same names and the same pairs.
        let mut reversed = folders.clone();
        reversed.reverse();
        run_report(&reversed, &out);
        let md_rev = std::fs::read_to_string(out.join("report.md")).unwrap();
        for (d, ed, base) in [(d1, "ed-s1", "base-s1"), (d3, "ed-s3", "base-s3")] {
            let pair = format!("{d:+.1} ({} against {})", descs[ed], descs[base]);
            assert!(md_rev.contains(&pair), "{pair} not in\n{md_rev}");
        }
        for d in descs.values() {
            assert!(
                md_rev.contains(&format!("| {d} | ")),
                "{d} not in\n{md_rev}"
            );
        }
        // One policy's second evaluation is told apart by its folder.
        let mut a = EvalArgs::for_policy(&dir.join("runs/ed-s1/policy.safetensors"));
        a.episodes = 6;
        a.batch = 6;
        a.out = Some(dir.join("ed-s1-again"));
        folders.push(crate::eval::run(a).unwrap());
        run_report(&folders, &out);
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(md.contains("| go2w ED active (ed-s1-again) | "), "{md}");
        // Two folders of one name in different places are named by their paths, and a second
        // seed-1 baseline gives the seed-1 ED results a pair each with it too.
        let mut again = |policy: &str, out: PathBuf| {
            let mut a =
                EvalArgs::for_policy(&dir.join(format!("runs/{policy}/policy.safetensors")));
            a.episodes = 6;
            a.batch = 6;
            a.out = Some(out);
            folders.push(crate::eval::run(a).unwrap());
        };
        again("ed-s1", dir.join("other").join("ed-s1-again"));
        again("base-s1", dir.join("base-s1-again"));
        run_report(&folders, &out);
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        for path in [
            dir.join("ed-s1-again"),
            dir.join("other").join("ed-s1-again"),
        ] {
            let name = format!("| go2w ED active ({}) | ", path.display());
            assert!(md.contains(&name), "{name} not in\n{md}");
        }
        let line = md
            .lines()
            .find(|l| l.starts_with("Go2-W: ED minus baseline"))
            .unwrap();
        assert!(
            line.contains("against go2w baseline active (base-s1-again))")
                && line.contains("against go2w baseline active (base-s1))"),
            "{line}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// `uprise report INPUTS --out OUT` with the other flags at their defaults.
    fn report_args(inputs: &[PathBuf], out: &Path) -> ReportArgs {
        ReportArgs {
            inputs: inputs.to_vec(),
            out: out.to_path_buf(),
            eval: Vec::new(),
            results: PathBuf::from("results"),
            episodes: 2048,
            terrain_episodes: 500,
            push_episodes: 256,
        }
    }

    fn run_report(inputs: &[PathBuf], out: &Path) {
        super::run(report_args(inputs, out)).unwrap();
    }

    /// `report --eval` runs a policy's three evaluations into `--results`, adds its run
    /// folder, reuses what is already there from the same evaluation, and refuses (before
    /// computing or writing anything) a folder of other results or a policy that is not one.
    #[test]
    fn report_eval_evaluates_reuses_and_refuses() {
        let dir = scratch("report-eval");
        let run = dir.join("my-run");
        std::fs::create_dir_all(&run).unwrap();
        tiny_policy(
            &run.join("policy.safetensors"),
            "go2w",
            WheelMode::Active,
            true,
            4,
        );
        std::fs::write(
            run.join("metrics.csv"),
            "iteration,success_rate,mean_reward,eval_success\n1,0.0,1.5,0.5\n",
        )
        .unwrap();
        let results = dir.join("results");
        let out = dir.join("report");
        let args = |episodes: usize, policies: &[PathBuf]| ReportArgs {
            eval: policies.to_vec(),
            results: results.clone(),
            episodes,
            terrain_episodes: 4,
            push_episodes: 2,
            ..report_args(&[], &out)
        };
        super::run(args(6, std::slice::from_ref(&run))).unwrap();
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        let folders = ["my-run-flat", "my-run-mixed", "my-run-pushes"];
        for (f, episodes) in folders.iter().zip([6, 4, 2]) {
            let m: crate::eval::Metrics = serde_json::from_str(
                &std::fs::read_to_string(results.join(f).join("metrics.json")).unwrap(),
            )
            .unwrap();
            assert_eq!(m.episodes, episodes, "{f}");
            assert!(
                md.contains(&format!("`{}`", results.join(f).display())),
                "{f}: {md}"
            );
        }
        assert!(md.contains("training_my-run.png"), "the run's curve: {md}");
        // Run again: the same evaluations are reused, not re-run (run.txt keeps its wall time).
        let run_txt = |f: &str| std::fs::read(results.join(f).join("run.txt")).unwrap();
        let before: Vec<_> = folders.iter().map(|f| run_txt(f)).collect();
        super::run(args(6, std::slice::from_ref(&run))).unwrap();
        let after: Vec<_> = folders.iter().map(|f| run_txt(f)).collect();
        assert_eq!(before, after);
        // Other episodes: refused, naming the folder; nothing is touched.
        let e = super::run(args(7, std::slice::from_ref(&run)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my-run-flat") && e.contains("episodes 6, not 7"),
            "{e}"
        );
        // The refusal of the same evaluation into another --results folder.
        let refusal = |results: PathBuf| {
            super::run(ReportArgs {
                results,
                ..args(6, std::slice::from_ref(&run))
            })
            .unwrap_err()
            .to_string()
        };
        // A folder of that name that is not a results folder: refused too.
        std::fs::create_dir_all(dir.join("other").join("my-run-flat")).unwrap();
        let e = refusal(dir.join("other"));
        assert!(e.contains("is not a results folder"), "{e}");
        // Results inside the report's folder, which the report replaces: refused.
        let e = refusal(out.join("results"));
        assert!(e.contains("inside --out"), "{e}");
        // Two policies of one run: their own results, the run's curve once.
        std::fs::copy(
            run.join("policy.safetensors"),
            run.join("policy_50.safetensors"),
        )
        .unwrap();
        let both = [run.clone(), run.join("policy_50.safetensors")];
        let two = dir.join("two");
        super::run(ReportArgs {
            out: two.clone(),
            ..args(6, &both)
        })
        .unwrap();
        assert!(results.join("my-run-50-flat").join("metrics.json").exists());
        let pngs: Vec<String> = std::fs::read_dir(&two)
            .unwrap()
            .map(|f| f.unwrap().file_name().to_string_lossy().to_string())
            .filter(|f| f.starts_with("training_"))
            .collect();
        assert_eq!(pngs, ["training_my-run.png"]);
        // A policy that does not load fails before the good one's evaluations run.
        let fresh = dir.join("fresh");
        let e = super::run(ReportArgs {
            results: fresh.clone(),
            ..args(6, &[run.clone(), dir.join("nope")])
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("nope"), "{e}");
        assert!(!fresh.exists());
        assert_eq!(std::fs::read_to_string(out.join("report.md")).unwrap(), md);
        assert!(!has_temp_folder(&dir) && !has_temp_folder(&results));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_inputs_name_the_training_settings_off_the_defaults() {
        let dir = scratch("report-settings");
        let policy = dir.join("policy.safetensors");
        // No config beside the policy.
        assert_eq!(settings_off_defaults(&policy), "(no config.toml)");
        // A run's resolved config: its seed, length and ED switch are other columns.
        let mut cfg = crate::train::TrainConfig {
            seed: 7,
            iterations: 3,
            ..Default::default()
        };
        cfg.task.reward.episode_factor = false;
        let text = toml::to_string(&cfg).unwrap();
        std::fs::write(dir.join("config.toml"), &text).unwrap();
        assert_eq!(settings_off_defaults(&policy), "-");
        cfg.ppo.init_std = 0.5;
        cfg.task.observation.mean_previous_action = true;
        std::fs::write(dir.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
        let cell = settings_off_defaults(&policy);
        assert!(cell.contains("`ppo.init_std = 0.5`"), "{cell}");
        assert!(
            cell.contains("`task.observation.mean_previous_action = true`"),
            "{cell}"
        );
        assert!(
            !cell.contains("seed") && !cell.contains("episode_factor"),
            "{cell}"
        );
        // A config written before a key existed reads that key as its default.
        let old: String = toml::to_string(&crate::train::TrainConfig::default())
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with("mean_previous_action"))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(dir.join("config.toml"), old).unwrap();
        assert_eq!(settings_off_defaults(&policy), "-");
        std::fs::write(dir.join("config.toml"), "robot = [").unwrap();
        assert!(settings_off_defaults(&policy).contains("does not read"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
