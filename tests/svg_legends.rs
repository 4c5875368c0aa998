//! Every figure the CLI draws keeps its legend off the data: each SVG is parsed, the legend box
//! (the first rectangle of the `legend` group, placed by its translation) is compared with every
//! plotted point (polyline vertices and circle centres of the `chart` group), and none may lie
//! inside it. The coupled runs' figures are drawn on the smallest layer the CLI runs.

mod cli_support;

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The value of attribute `name` in one tag's text.
fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let start = tag.find(&key)? + key.len();
    let end = tag[start..].find('"')?;
    Some(tag[start..start + end].to_string())
}

fn num(tag: &str, name: &str) -> f64 {
    attr(tag, name)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no numeric {name} in {tag}"))
}

/// The text of the group `<g class="NAME" ...>` and its opening tag.
fn group<'a>(svg: &'a str, name: &str) -> (&'a str, &'a str) {
    let open = format!("<g class=\"{name}\"");
    let start = svg.find(&open).unwrap_or_else(|| panic!("no {name} group"));
    let tag_end = start + svg[start..].find('>').unwrap() + 1;
    let end = tag_end + svg[tag_end..].find("</g>").unwrap();
    (&svg[start..tag_end], &svg[tag_end..end])
}

/// Every opening tag `<NAME ...>` in `text`.
fn tags<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    let open = format!("<{name} ");
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(&open) {
        let end = i + rest[i..].find('>').unwrap();
        out.push(&rest[i..=end]);
        rest = &rest[end..];
    }
    out
}

/// A box (x0, y0, x1, y1) in the figure's pixels.
type Frame = (f64, f64, f64, f64);

/// The legend box in the figure's coordinates, and the plotted points.
fn legend_and_points(svg: &str) -> (Frame, Vec<(f64, f64)>) {
    let (legend_tag, legend) = group(svg, "legend");
    let transform = attr(legend_tag, "transform").unwrap_or_default();
    let dy: f64 = transform
        .trim_start_matches("translate(")
        .trim_end_matches(')')
        .split(',')
        .nth(1)
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0.0);
    let rect = tags(legend, "rect")
        .into_iter()
        .find(|r| attr(r, "fill").as_deref() == Some("none"))
        .expect("a framed legend box");
    let (x, y) = (num(rect, "x"), num(rect, "y") + dy);
    let bbox = (x, y, x + num(rect, "width"), y + num(rect, "height"));
    let (_, chart) = group(svg, "chart");
    let mut points = Vec::new();
    for p in tags(chart, "polyline") {
        for pair in attr(p, "points").unwrap_or_default().split_whitespace() {
            if let Some((a, b)) = pair.split_once(',') {
                points.push((a.parse().unwrap(), b.parse().unwrap()));
            }
        }
    }
    for c in tags(chart, "circle") {
        points.push((num(c, "cx"), num(c, "cy")));
    }
    (bbox, points)
}

/// The legend findings of every SVG in `folder`, which must hold at least `at_least`.
fn every_figure_in(folder: &Path, at_least: usize) -> Vec<String> {
    let drawn: Vec<PathBuf> = std::fs::read_dir(folder)
        .unwrap_or_else(|e| panic!("{}: {e}", folder.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "svg"))
        .collect();
    assert!(
        drawn.len() >= at_least,
        "{}: {} figure(s), expected {at_least}",
        folder.display(),
        drawn.len()
    );
    drawn.iter().filter_map(|p| finding(p)).collect()
}

/// What is wrong with one figure's legend, if anything.
fn finding(svg: &Path) -> Option<String> {
    let hidden = covered(svg);
    (!hidden.is_empty()).then(|| {
        format!(
            "{}: the legend covers {} plotted points, e.g. {:?}",
            svg.display(),
            hidden.len(),
            &hidden[..hidden.len().min(3)]
        )
    })
}

fn run(args: &[&str]) {
    let out = cli_support::run(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn covered(svg: &Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(svg).unwrap();
    let ((x0, y0, x1, y1), points) = legend_and_points(&text);
    assert!(!points.is_empty(), "{}: no plotted points", svg.display());
    points
        .into_iter()
        .filter(|&(x, y)| x >= x0 && x <= x1 && y >= y0 && y <= y1)
        .collect()
}

#[test]
fn the_checker_sees_a_legend_drawn_over_the_data() {
    // The same figure with its legend group moved up onto the plotted area.
    let dir = std::env::temp_dir().join(format!("fm-svg-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("plan.svg");
    run(&["plan", "--svg", svg.to_str().unwrap()]);
    assert!(covered(&svg).is_empty());
    let text = std::fs::read_to_string(&svg).unwrap();
    let (tag, _) = group(&text, "legend");
    let moved = text.replace(tag, "<g class=\"legend\" transform=\"translate(0,60)\">");
    std::fs::write(&svg, moved).unwrap();
    let hidden = covered(&svg);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        !hidden.is_empty(),
        "a legend over the curves went unnoticed"
    );
}

#[test]
fn no_figure_the_cli_draws_has_its_legend_over_plotted_points() {
    let dir = std::env::temp_dir().join(format!("fm-svg-legends-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str| -> PathBuf { dir.join(name) };
    let history = format!("{ROOT}/examples/history_staircase.csv");
    let recording = format!("{ROOT}/tests/data/sample-run.mcap");
    let figures: Vec<(String, Vec<String>)> = vec![
        ("plan.svg", vec!["plan"]),
        (
            "plan-transient.svg",
            vec!["plan", "--allow-transient", "--target", "0.3sn"],
        ),
        ("forecast.svg", vec!["forecast", "--horizon-s", "60"]),
        (
            "forecast-history.svg",
            vec!["forecast", "--history", &history, "--horizon-s", "60"],
        ),
        (
            "pfail-theory.svg",
            vec!["pfail", "--sweep-rates", "20,40,100,200kPa/min"],
        ),
        (
            "profile-cartoon.svg",
            vec!["profile", "--boundary-pressure", "0.3sn"],
        ),
        ("audit-show.svg", vec!["audit", "show", &recording]),
    ]
    .into_iter()
    .map(|(name, args)| {
        let path = file(name).display().to_string();
        let mut args: Vec<String> = args.into_iter().map(String::from).collect();
        args.extend(["--svg".to_string(), path.clone()]);
        (path, args)
    })
    .collect();
    let mut failures = Vec::new();
    for (path, args) in &figures {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run(&args);
        failures.extend(finding(Path::new(path)).map(|f| format!("{args:?}: {f}")));
    }
    // `calibrate --svg DIR` writes one figure per group of the rows it is given.
    let calibrated = file("calibrate");
    std::fs::create_dir_all(&calibrated).unwrap();
    run(&[
        "calibrate",
        "--scene",
        &format!("{ROOT}/configs/paper_L72.toml"),
        &format!("{ROOT}/tests/data/coupled_L72_c1_seed2.jsonl"),
        "--svg",
        calibrated.to_str().unwrap(),
    ]);
    failures.extend(every_figure_in(&calibrated, 1));
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn no_figure_of_the_coupled_runs_or_the_benchmarks_has_its_legend_over_plotted_points() {
    let dir = cli_support::TempDir::new("svg-coupled");
    let cache = dir.path("cache");
    let mut failures = Vec::new();
    // simulate and sweep write fig:dilation, fig:Kbeta A and B and fig:theory into a folder.
    for (name, args) in [
        ("simulate", vec!["simulate", "--rate", "200kPa/min"]),
        ("sweep", vec!["sweep", "--rates", "100,200kPa/min"]),
    ] {
        let folder = dir.path(name);
        let mut a: Vec<String> = args.into_iter().map(String::from).collect();
        a.extend(cli_support::tiny_coupled_scene());
        a.extend([
            "--cache-dir".into(),
            cache.clone(),
            "--svg".into(),
            folder.clone(),
        ]);
        run(&a.iter().map(String::as_str).collect::<Vec<_>>());
        failures.extend(every_figure_in(Path::new(&folder), 4));
    }
    let pareto = dir.path("speed-vs-error.svg");
    run(&["bench", "speed-vs-error", "--quick", "--svg", &pareto]);
    failures.extend(finding(Path::new(&pareto)));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
