//! Launch files: TOML, every table with `deny_unknown_fields`, checked before anything starts.
//!
//! ```toml
//! run = "demo"                 # run id (a ROS 2 name token): services are /dem/<run>/...
//! grace_s = 5.0                # stop: SIGTERM in reverse start order, SIGKILL after this
//!
//! [args]                       # launch arguments: `{key}` in args/env/exec, `--set key=value`
//! law = "pi"
//!
//! [[node]]
//! name = "servo"               # unique, a ROS 2 name token (also a valid iceoryx2 node name)
//! exec = "dem-servo"           # workspace binary next to `dem`, a program on PATH, or a path
//! args = ["--run", "{run}", "--node-name", "{name}", "--law", "{law}"]
//! env = { IOX2_LOG_LEVEL = "Error" }
//! restart = "on-failure"       # or "never" (the default)
//! max_restarts = 3             # with on-failure (default 3)
//! ready = "iceoryx2"           # when nodes `after` it may start: its iceoryx2 node exists
//!                              # ("iceoryx2", the default) or it was spawned ("started")
//! ready_timeout_s = 10.0
//!
//! [[node]]
//! name = "sim"
//! exec = "dem-sim"
//! args = ["--run", "{run}", "--checkpoint", "{dir}/../fixtures/a.lab.json", "--periods", "3000"]
//! after = ["servo"]            # start order; unknown names and cycles are errors
//! required = true              # when it ends, the launch stops the other nodes
//! ```
//!
//! Substitutions: `{run}`, `{name}` (the node's name), `{dir}` (the directory of the launch
//! file, absolute, so paths relative to the file can be written `{dir}/...`) and every key of
//! `[args]`. Any other `{identifier}` is an error; other braces are kept as they are.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use serde::Deserialize;
use toml::Spanned;

/// What happens when a node exits with a failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// A failure stops the whole launch.
    #[default]
    Never,
    /// Restart it, up to `max_restarts` times; then the failure stops the launch.
    OnFailure,
}

/// When a node counts as ready for the nodes that start after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
pub enum Ready {
    /// Once an iceoryx2 node of its process exists (or it has exited successfully).
    #[default]
    #[serde(rename = "iceoryx2")]
    Iceoryx2,
    /// As soon as it is spawned.
    #[serde(rename = "started")]
    Started,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    run: Spanned<String>,
    grace_s: Option<Spanned<f64>>,
    #[serde(default)]
    args: BTreeMap<String, Spanned<String>>,
    #[serde(default)]
    node: Vec<Spanned<RawNode>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNode {
    name: Spanned<String>,
    exec: Spanned<String>,
    #[serde(default)]
    args: Vec<Spanned<String>>,
    #[serde(default)]
    env: BTreeMap<String, Spanned<String>>,
    #[serde(default)]
    restart: Restart,
    max_restarts: Option<Spanned<u32>>,
    #[serde(default)]
    after: Vec<Spanned<String>>,
    #[serde(default)]
    required: bool,
    #[serde(default)]
    ready: Ready,
    ready_timeout_s: Option<Spanned<f64>>,
}

/// A node ready to be started.
#[derive(Debug, Clone)]
pub struct NodePlan {
    /// Its name (the `[name] ` prefix of its output).
    pub name: String,
    /// The program.
    pub program: PathBuf,
    /// Its arguments, substituted.
    pub args: Vec<String>,
    /// Extra environment, substituted (plus `DEM_RUN` and `DEM_NODE_NAME`).
    pub env: Vec<(String, String)>,
    /// Restart policy.
    pub restart: Restart,
    /// Restarts allowed with `on-failure`.
    pub max_restarts: u32,
    /// Nodes it starts after.
    pub after: Vec<String>,
    /// When it ends the launch stops.
    pub required: bool,
    /// Its readiness for the nodes after it.
    pub ready: Ready,
    /// How long nodes after it wait for its readiness.
    pub ready_timeout: Duration,
    /// Line of its `[[node]]` table.
    pub line: usize,
}

/// A checked launch file.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The file.
    pub file: PathBuf,
    /// The run id.
    pub run: String,
    /// Grace period of the shutdown.
    pub grace: Duration,
    /// The nodes in start order.
    pub nodes: Vec<NodePlan>,
}

/// Line (1-based) of byte `offset` of `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

struct Ctx<'a> {
    file: &'a Path,
    text: &'a str,
}

impl Ctx<'_> {
    fn at<T>(&self, spanned: &Spanned<T>) -> String {
        format!(
            "{}:{}",
            self.file.display(),
            line_of(self.text, spanned.span().start)
        )
    }

    fn err<T>(
        &self,
        spanned: &Spanned<T>,
        field: &str,
        msg: impl std::fmt::Display,
    ) -> anyhow::Error {
        anyhow!("{}: {field}: {msg}", self.at(spanned))
    }
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Replaces every `{identifier}` of `text` by its value in `vars`.
pub fn substitute(text: &str, vars: &BTreeMap<String, String>) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let after = &rest[open + 1..];
        match after.find('}') {
            Some(close) if is_identifier(&after[..close]) => {
                let key = &after[..close];
                match vars.get(key) {
                    Some(v) => out.push_str(v),
                    None => {
                        return Err(format!(
                            "unknown substitution `{{{key}}}`; known: {}",
                            vars.keys()
                                .map(|k| format!("{{{k}}}"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ));
                    }
                }
                rest = &after[close + 1..];
            }
            _ => {
                out.push('{');
                rest = after;
            }
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// Reads and checks a launch file, with `--set key=value` overrides (`run`, `grace_s`, or a
/// key of `[args]`).
pub fn load(file: &Path, sets: &[String]) -> Result<Plan> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading launch file {}", file.display()))?;
    let raw: RawFile =
        toml::from_str(&text).map_err(|e| anyhow!("launch file {}: {e}", file.display()))?;
    let cx = Ctx { file, text: &text };
    let dir = file
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."));
    let dir = std::fs::canonicalize(dir)
        .with_context(|| format!("resolving the directory of {}", file.display()))?;

    // top-level keys, then the overrides
    let mut run = raw.run.get_ref().clone();
    if let Err(e) = dem_msgs::validate_token("run id", &run) {
        return Err(cx.err(&raw.run, "run", e));
    }
    let mut grace_s = 5.0;
    if let Some(g) = &raw.grace_s {
        grace_s = *g.get_ref();
        if !(grace_s.is_finite() && grace_s > 0.0) {
            return Err(cx.err(g, "grace_s", format!("{grace_s}; allowed: finite and > 0")));
        }
    }
    let mut vars: BTreeMap<String, String> = BTreeMap::new();
    for (key, value) in &raw.args {
        if !is_identifier(key) || ["run", "name", "dir"].contains(&key.as_str()) {
            return Err(cx.err(
                value,
                &format!("args.{key}"),
                "an argument name must be an identifier other than run, name and dir",
            ));
        }
        vars.insert(key.clone(), value.get_ref().clone());
    }
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .with_context(|| format!("--set `{set}`: expected KEY=VALUE"))?;
        match key {
            "run" => {
                dem_msgs::validate_token("run id", value)
                    .map_err(|e| anyhow!("--set run={value}: {e}"))?;
                run = value.to_string();
            }
            "grace_s" => {
                grace_s = value
                    .parse::<f64>()
                    .ok()
                    .filter(|g| g.is_finite() && *g > 0.0)
                    .with_context(|| {
                        format!("--set grace_s={value}: allowed: a finite number > 0")
                    })?;
            }
            k if vars.contains_key(k) => {
                vars.insert(k.to_string(), value.to_string());
            }
            k => bail!(
                "--set {k}={value}: unknown key `{k}`; allowed: run, grace_s{}",
                vars.keys().map(|k| format!(", {k}")).collect::<String>()
            ),
        }
    }
    vars.insert("run".to_string(), run.clone());
    vars.insert("dir".to_string(), dir.display().to_string());

    if raw.node.is_empty() {
        bail!(
            "launch file {}: no [[node]] entries; a launch file starts at least one node",
            file.display()
        );
    }

    // names
    let mut index: HashMap<String, usize> = HashMap::new();
    for (i, n) in raw.node.iter().enumerate() {
        let name = n.get_ref().name.get_ref();
        let field = format!("node[{i}].name");
        dem_msgs::validate_token("node name", name)
            .map_err(|e| cx.err(&n.get_ref().name, &field, e))?;
        if let Some(&j) = index.get(name) {
            return Err(cx.err(
                &n.get_ref().name,
                &field,
                format!(
                    "duplicate node name `{name}` (first at {})",
                    cx.at(&raw.node[j])
                ),
            ));
        }
        index.insert(name.clone(), i);
    }

    // nodes
    let mut nodes = Vec::with_capacity(raw.node.len());
    for (i, sn) in raw.node.iter().enumerate() {
        let n = sn.get_ref();
        let name = n.name.get_ref().clone();
        let label = format!("node[{i}] `{name}`");
        let mut vars = vars.clone();
        vars.insert("name".to_string(), name.clone());
        let exec = substitute(n.exec.get_ref(), &vars)
            .map_err(|e| cx.err(&n.exec, &format!("{label}.exec"), e))?;
        let program = crate::proc::resolve_exec(&exec, &dir)
            .map_err(|e| cx.err(&n.exec, &format!("{label}.exec"), format!("`{exec}` {e}")))?;
        let mut args = Vec::with_capacity(n.args.len());
        for (k, a) in n.args.iter().enumerate() {
            args.push(
                substitute(a.get_ref(), &vars)
                    .map_err(|e| cx.err(a, &format!("{label}.args[{k}]"), e))?,
            );
        }
        let mut env = vec![
            ("DEM_RUN".to_string(), run.clone()),
            ("DEM_NODE_NAME".to_string(), name.clone()),
        ];
        for (k, v) in &n.env {
            if k.is_empty() || k.contains('=') || k.contains('\0') {
                return Err(cx.err(
                    v,
                    &format!("{label}.env"),
                    format!("`{k}` is not a variable name"),
                ));
            }
            env.push((
                k.clone(),
                substitute(v.get_ref(), &vars)
                    .map_err(|e| cx.err(v, &format!("{label}.env.{k}"), e))?,
            ));
        }
        let max_restarts = match (&n.max_restarts, n.restart) {
            (Some(m), Restart::OnFailure) => *m.get_ref(),
            (None, Restart::OnFailure) => 3,
            (Some(m), Restart::Never) => {
                return Err(cx.err(
                    m,
                    &format!("{label}.max_restarts"),
                    "only meaningful with restart = \"on-failure\"",
                ));
            }
            (None, Restart::Never) => 0,
        };
        let ready_timeout = match &n.ready_timeout_s {
            Some(t) if !(t.get_ref().is_finite() && *t.get_ref() >= 0.0) => {
                return Err(cx.err(
                    t,
                    &format!("{label}.ready_timeout_s"),
                    format!("{}; allowed: finite and >= 0", t.get_ref()),
                ));
            }
            Some(t) => Duration::from_secs_f64(*t.get_ref()),
            None => Duration::from_secs(10),
        };
        let mut after = Vec::new();
        for (k, a) in n.after.iter().enumerate() {
            if !index.contains_key(a.get_ref()) {
                let mut known: Vec<&str> = index.keys().map(String::as_str).collect();
                known.sort_unstable();
                return Err(cx.err(
                    a,
                    &format!("{label}.after[{k}]"),
                    format!(
                        "unknown node `{}`; the nodes are: {}",
                        a.get_ref(),
                        known.join(", ")
                    ),
                ));
            }
            after.push(a.get_ref().clone());
        }
        nodes.push(NodePlan {
            name,
            program,
            args,
            env,
            restart: n.restart,
            max_restarts,
            after,
            required: n.required,
            ready: n.ready,
            ready_timeout,
            line: line_of(&text, sn.span().start),
        });
    }

    let order = start_order(&nodes).map_err(|cycle| {
        let first = &nodes[cycle[0]];
        let path: Vec<&str> = cycle
            .iter()
            .chain(std::iter::once(&cycle[0]))
            .map(|&i| nodes[i].name.as_str())
            .collect();
        anyhow!(
            "{}:{}: node `{}`.after: dependency cycle {}",
            file.display(),
            first.line,
            first.name,
            path.join(" -> ")
        )
    })?;
    let mut slots: Vec<Option<NodePlan>> = nodes.into_iter().map(Some).collect();
    let nodes = order.iter().filter_map(|&i| slots[i].take()).collect();
    Ok(Plan {
        file: file.to_path_buf(),
        run,
        grace: Duration::from_secs_f64(grace_s),
        nodes,
    })
}

/// Start order: every node after the nodes it names in `after`, otherwise file order. A cycle
/// is returned as the list of its node indices.
fn start_order(nodes: &[NodePlan]) -> Result<Vec<usize>, Vec<usize>> {
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.name.as_str(), i))
        .collect();
    let deps: Vec<Vec<usize>> = nodes
        .iter()
        .map(|n| {
            n.after
                .iter()
                .filter_map(|a| index.get(a.as_str()).copied())
                .collect()
        })
        .collect();
    let mut done = vec![false; nodes.len()];
    let mut order = Vec::with_capacity(nodes.len());
    while order.len() < nodes.len() {
        let next = (0..nodes.len()).find(|&i| !done[i] && deps[i].iter().all(|&d| done[d]));
        match next {
            Some(i) => {
                done[i] = true;
                order.push(i);
            }
            None => {
                // every remaining node waits for another remaining one: walk until a repeat
                let start = (0..nodes.len()).find(|&i| !done[i]).unwrap_or(0);
                let mut path = vec![start];
                let mut at = start;
                loop {
                    let Some(&d) = deps[at].iter().find(|&&d| !done[d]) else {
                        return Err(path);
                    };
                    if let Some(pos) = path.iter().position(|&p| p == d) {
                        return Err(path[pos..].to_vec());
                    }
                    path.push(d);
                    at = d;
                }
            }
        }
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("dem_cli_file_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn substitution() {
        let vars: BTreeMap<String, String> = [("run", "r1"), ("name", "sim")]
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        assert_eq!(
            substitute("--run={run}/{name}", &vars).unwrap(),
            "--run=r1/sim"
        );
        assert_eq!(substitute(r#"{"a": 1}"#, &vars).unwrap(), r#"{"a": 1}"#);
        assert_eq!(substitute("{", &vars).unwrap(), "{");
        let e = substitute("{law}", &vars).unwrap_err();
        assert!(e.contains("`{law}`") && e.contains("{run}"), "{e}");
    }

    #[test]
    fn order_and_errors() {
        let ok = write(
            "ok.toml",
            "run = \"r\"\n[args]\nn = \"3\"\n[[node]]\nname = \"b\"\nexec = \"sh\"\nafter = [\"a\"]\nargs = [\"-c\", \"exit {n}\"]\n[[node]]\nname = \"a\"\nexec = \"sh\"\n",
        );
        let plan = load(&ok, &["n=4".to_string(), "run=other".to_string()]).unwrap();
        assert_eq!(plan.run, "other");
        let names: Vec<&str> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert_eq!(plan.nodes[1].args, ["-c", "exit 4"]);
        assert_eq!(plan.nodes[1].line, 4);
        let e = load(&ok, &["nope=1".to_string()]).unwrap_err().to_string();
        assert!(e.contains("unknown key `nope`") && e.contains(", n"), "{e}");

        let cycle = write(
            "cycle.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nafter = [\"b\"]\n[[node]]\nname = \"b\"\nexec = \"sh\"\nafter = [\"a\"]\n",
        );
        let e = load(&cycle, &[]).unwrap_err().to_string();
        assert!(
            e.contains("cycle.toml:2") && e.contains("a -> b -> a"),
            "{e}"
        );
        let own = write(
            "own.toml",
            "run = \"r\"\n[[node]]\nname = \"a\"\nexec = \"sh\"\nafter = [\"a\"]\n",
        );
        let e = load(&own, &[]).unwrap_err().to_string();
        assert!(e.contains("a -> a"), "{e}");
    }
}
