//! Tests against real third-party servers and tools on this machine: the shared build cache
//! against nginx (WebDAV `PUT`) on loopback, and `vtex build --emit ninja` run by ninja.
//! Not part of `cargo test` (they need Debian's `nginx` and `ninja-build`); `.ci/run` installs
//! both and runs `cargo test --test servers`. A missing tool fails the test that needs it.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tool(name: &str) -> PathBuf {
    for dir in ["/usr/sbin", "/usr/bin", "/usr/local/bin", "/usr/local/sbin"] {
        let p = Path::new(dir).join(name);
        if p.is_file() {
            return p;
        }
    }
    panic!(
        "{name} not found: these tests need Debian's nginx and ninja-build (.ci/run installs them: apt-get install nginx ninja-build)"
    );
}

fn vtex(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vtex"))
        .current_dir(dir)
        .args(args)
        .env_remove("VTEX_CACHE")
        .output()
        .expect("vtex runs")
}

fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "vtex failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// nginx serving a temporary folder with WebDAV `PUT` on a free loopback port; stopped on drop.
struct Nginx {
    child: Child,
    port: u16,
    /// The served folder: `ac/` and `cas/` appear in it.
    root: PathBuf,
    _dir: tempfile::TempDir,
}

impl Nginx {
    fn start() -> Nginx {
        let bin = tool("nginx");
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let root = d.join("root");
        let tmp = d.join("tmp");
        for p in [&root, &tmp] {
            std::fs::create_dir_all(p).expect("mkdir");
            // nginx's workers run as `nobody` when started by root.
            std::fs::set_permissions(p, std::os::unix::fs::PermissionsExt::from_mode(0o777))
                .expect("chmod");
        }
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let conf = format!(
            "master_process off;\ndaemon off;\npid {d}/nginx.pid;\nerror_log {d}/error.log;\n\
             events {{ worker_connections 64; }}\n\
             http {{\n  access_log off;\n  client_body_temp_path {t}/body;\n  proxy_temp_path {t}/proxy;\n\
               fastcgi_temp_path {t}/fastcgi;\n  uwsgi_temp_path {t}/uwsgi;\n  scgi_temp_path {t}/scgi;\n\
               client_max_body_size 0;\n\
               server {{\n    listen 127.0.0.1:{port};\n    root {r};\n\
                 location / {{\n      dav_methods PUT;\n      create_full_put_path on;\n      dav_access user:rw group:rw all:r;\n    }}\n  }}\n}}\n",
            d = d.display(),
            t = tmp.display(),
            r = root.display(),
        );
        std::fs::write(d.join("nginx.conf"), conf).expect("write conf");
        let child = Command::new(bin)
            .args(["-c", &d.join("nginx.conf").display().to_string(), "-p"])
            .arg(d)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("nginx starts");
        let start = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "nginx did not listen on {port}: {}",
                std::fs::read_to_string(d.join("error.log")).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Nginx {
            child,
            port,
            root,
            _dir: dir,
        }
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Nginx {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The manifests of the figure pipelines (all but the one that needs ../shared).
const PIPELINES: [&str; 7] = ["demo", "fig4", "fig6", "fig7", "fig8", "fig9", "fig10"];

/// A fresh checkout of the fixtures: their own copy, with no outputs and no build state.
fn checkout(into: &Path) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).expect("mkdir");
        for e in std::fs::read_dir(from).expect("read_dir").flatten() {
            let name = e.file_name();
            let n = name.to_string_lossy();
            if n == "out" || n.starts_with(".vtex-build") {
                continue;
            }
            let (src, dst) = (e.path(), to.join(&name));
            if src.is_dir() {
                copy(&src, &dst);
            } else {
                std::fs::copy(&src, &dst).expect("copy");
            }
        }
    }
    let f = into.join("fixtures");
    copy(&root().join("fixtures"), &f);
    f.join("pipelines")
}

/// Build every figure pipeline in `pipelines` with `extra` flags; the reports.
fn build_all(pipelines: &Path, extra: &[&str]) -> Vec<Value> {
    PIPELINES
        .iter()
        .map(|p| {
            let manifest = format!("{p}.toml");
            let mut args = vec!["build", manifest.as_str(), "--json"];
            args.extend_from_slice(extra);
            json(&vtex(pipelines, &args))
        })
        .collect()
}

fn sum(reports: &[Value], key: &str) -> u64 {
    reports.iter().map(|r| r[key].as_u64().unwrap_or(0)).sum()
}

/// Every output file of a pipelines folder (out/ and images/), relative path -> bytes.
fn outputs(pipelines: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let mut entries: Vec<_> = std::fs::read_dir(d).expect("read_dir").flatten().collect();
        entries.sort_by_key(|e| e.file_name());
        for e in entries {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    let mut v = Vec::new();
    for sub in ["out", "images"] {
        walk(pipelines, &pipelines.join(sub), &mut v);
    }
    v
}

fn assert_same(a: &[(String, Vec<u8>)], b: &[(String, Vec<u8>)]) {
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b));
    for ((n, x), (_, y)) in a.iter().zip(b) {
        assert!(x == y, "{n} differs");
    }
}

#[test]
fn a_second_checkout_builds_from_the_cache_alone_and_bad_blobs_are_rebuilt() {
    let mut server = Nginx::start();
    let url = server.url();
    let a_dir = tempfile::tempdir().expect("tempdir");
    let a = checkout(a_dir.path());
    let first = build_all(&a, &["--cache", &url]);
    let steps = sum(&first, "steps_run");
    assert!(steps >= 20, "{steps} steps");
    assert_eq!(sum(&first, "cache_uploads"), steps);
    assert_eq!(sum(&first, "cache_errors"), 0);
    let want = outputs(&a);

    // A second checkout, empty local state: everything comes from the cache.
    let b_dir = tempfile::tempdir().expect("tempdir");
    let b = checkout(b_dir.path());
    let second = build_all(&b, &["--cache", &url]);
    assert_eq!(sum(&second, "steps_run"), 0);
    assert_eq!(sum(&second, "cache_hits"), steps);
    assert_eq!(sum(&second, "cache_errors"), 0);
    assert_same(&want, &outputs(&b));
    // And it is a normal local state afterwards: a no-op build runs nothing.
    let again = build_all(&b, &["--cache", &url]);
    assert_eq!(sum(&again, "steps_skipped"), steps);
    // --explain says where a step came from.
    let e_dir = tempfile::tempdir().expect("tempdir");
    let e = checkout(e_dir.path());
    let out = vtex(&e, &["build", "demo.toml", "--explain", "--cache", &url]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success()
            && err.contains("vtex: explain: demo: from the cache: never built; from the cache"),
        "{err}"
    );

    // A blob corrupted on the server: detected, that step runs here, the outputs are right.
    let cas = server.root.join("cas");
    let mut blobs: Vec<PathBuf> = std::fs::read_dir(&cas)
        .expect("cas/")
        .flatten()
        .map(|e| e.path())
        .collect();
    blobs.sort();
    std::fs::write(&blobs[blobs.len() / 2], b"not what the digest says").expect("corrupt");
    // And an entry that is not an ActionResult at all.
    let mut entries: Vec<PathBuf> = std::fs::read_dir(server.root.join("ac"))
        .expect("ac/")
        .flatten()
        .map(|e| e.path())
        .collect();
    entries.sort();
    std::fs::write(&entries[0], [0x12u8, 0xff, 0xff, 0xff, 0x7f]).expect("corrupt");
    let c_dir = tempfile::tempdir().expect("tempdir");
    let c = checkout(c_dir.path());
    let third = build_all(&c, &["--cache", &url]);
    assert!(sum(&third, "cache_errors") >= 1);
    assert!(sum(&third, "steps_run") >= 1);
    assert_eq!(sum(&third, "steps_run") + sum(&third, "cache_hits"), steps);
    assert_same(&want, &outputs(&c));

    // An unreachable cache is a warning; the build goes on locally.
    server.stop();
    let d_dir = tempfile::tempdir().expect("tempdir");
    let d = checkout(d_dir.path());
    let out = vtex(&d, &["build", "demo.toml", "--cache", &url]);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("vtex: warning:") && err.contains("cache"),
        "{err}"
    );
}

#[test]
fn killing_the_server_mid_build_leaves_a_correct_local_build() {
    let mut server = Nginx::start();
    let url = server.url();
    let local_dir = tempfile::tempdir().expect("tempdir");
    let local = checkout(local_dir.path());
    json(&vtex(&local, &["build", "fig7.toml", "--json"]));
    let dir = tempfile::tempdir().expect("tempdir");
    let p = checkout(dir.path());
    let mut child = Command::new(env!("CARGO_BIN_EXE_vtex"))
        .current_dir(&p)
        .args(["build", "fig7.toml", "-j", "1", "--cache", &url])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("vtex runs");
    // Kill the server as soon as the first step has finished (and uploaded).
    let stdout = child.stdout.take().expect("stdout");
    let mut lines = BufReader::new(stdout).lines();
    let first = lines.next().expect("a line").expect("utf-8");
    assert!(first.contains(": ran in "), "{first}");
    server.stop();
    let rest: Vec<String> = lines.map_while(|l| l.ok()).collect();
    let status = child.wait().expect("wait");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    assert!(
        rest.last()
            .is_some_and(|l| l.contains("cache: ") && l.contains("0 failed")),
        "{rest:?}"
    );
    assert!(err.contains("cache"), "the dead server is reported: {err}");
    assert_same(&outputs(&local), &outputs(&p));
}

/// `vtex build --emit ninja` then ninja gives the outputs `vtex build` gives; a second ninja
/// run has nothing to do, and an edited material library (read at run time, known to ninja
/// through the depfiles) rebuilds what used it.
#[test]
fn emit_ninja_builds_the_same_outputs_with_ninja() {
    let ninja = tool("ninja");
    let a_dir = tempfile::tempdir().expect("tempdir");
    let a = checkout(a_dir.path());
    let b_dir = tempfile::tempdir().expect("tempdir");
    let b = checkout(b_dir.path());
    for p in ["demo", "fig7", "fig10"] {
        let manifest = format!("{p}.toml");
        json(&vtex(&a, &["build", manifest.as_str(), "--json"]));
        let emitted = json(&vtex(
            &b,
            &["build", manifest.as_str(), "--emit", "ninja", "--json"],
        ));
        assert!(emitted["steps"].as_u64().unwrap() >= 3);
        let run = Command::new(&ninja)
            .current_dir(&b)
            .output()
            .expect("ninja runs");
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stdout)
        );
        let again = Command::new(&ninja)
            .current_dir(&b)
            .output()
            .expect("ninja runs");
        assert!(
            String::from_utf8_lossy(&again.stdout).contains("no work to do"),
            "{}",
            String::from_utf8_lossy(&again.stdout)
        );
    }
    let files = |d: &Path| -> Vec<(String, Vec<u8>)> {
        outputs(d)
            .into_iter()
            .filter(|(n, _)| !n.ends_with(".d"))
            .collect()
    };
    assert_same(&files(&a), &files(&b));
    // fig10.toml is the last manifest emitted: its build.ninja is the one in the folder.
    let lib = b.join("../samples/buildings.mtl");
    let mut text = std::fs::read_to_string(&lib).expect("read mtl");
    text.push_str("# edited\n");
    std::fs::write(&lib, text).expect("write mtl");
    let run = Command::new(&ninja)
        .current_dir(&b)
        .output()
        .expect("ninja runs");
    let log = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success() && log.contains("vtex bake"), "{log}");
}

/// Names ninja must carry (issue 30): a manifest whose name holds a newline is refused before
/// anything is written, and outputs and a manifest named with spaces, quotes, `$`, `$(...)`, `|`
/// and `:` build with ninja (and names its depfiles cannot carry are refused), record their depfiles (`ninja -t deps`) and run no command hidden in
/// a name.
#[test]
fn emit_ninja_carries_hostile_names_or_refuses_them() {
    let ninja = tool("ninja");
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    for f in ["lawn.obj", "lawn.mtl"] {
        std::fs::copy(root().join("fixtures/samples").join(f), d.join(f)).expect("copy");
    }
    std::fs::copy(root().join("fixtures/bases/plane.obj"), d.join("plane.obj")).expect("copy");
    let manifest = "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"o u t/$x $(touch PWNED) #a:b.vtex\"\nresolution = 8\n\
         [map.plane]\ninput = \"plane.obj\"\ntexel = \"@lawn\"\noutput = \"o u t/p$$.vpatch\"\nheight = 0.1\n";
    // Refused with exit 2 and `needle`, nothing written.
    let refused = |name: &str, text: &str, needle: &str| {
        std::fs::write(d.join(name), text).expect("write");
        let out = vtex(d, &["build", name, "--emit", "ninja"]);
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(needle), "{err}");
        assert!(!d.join("build.ninja").exists());
        std::fs::remove_file(d.join(name)).expect("rm");
    };
    // A newline in the manifest's name: ninja cannot carry it.
    refused("m\ntouch PWNED\n.toml", manifest, "newline");
    // Characters ninja's depfiles cannot carry, in a step's output.
    refused(
        "q.toml",
        &manifest.replace("#a", "it's |"),
        "depfile reader cannot carry",
    );
    // The manifest's own name is no step's input or output: quotes and `|` are carried.
    let name = "my 'm' $y|z.toml";
    std::fs::write(d.join(name), manifest).expect("write");
    json(&vtex(d, &["build", name, "--emit", "ninja", "--json"]));
    let run = |args: &[&str]| {
        let o = Command::new(&ninja)
            .current_dir(d)
            .args(args)
            .output()
            .expect("ninja runs");
        assert!(
            o.status.success(),
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    run(&[]);
    assert!(d.join("o u t/$x $(touch PWNED) #a:b.vtex").is_file());
    assert!(d.join("o u t/p$$.vpatch").is_file());
    assert!(!d.join("PWNED").exists(), "a name ran as a command");
    assert!(run(&[]).contains("no work to do"));
    // The depfile reached ninja: the material library is a recorded dependency of the bake.
    let deps = run(&["-t", "deps"]);
    assert!(deps.contains("lawn.mtl"), "{deps}");
    let mut mtl = std::fs::read_to_string(d.join("lawn.mtl")).expect("read");
    mtl.push_str("# edited\n");
    std::fs::write(d.join("lawn.mtl"), mtl).expect("write");
    assert!(run(&[]).contains("vtex bake lawn"));
    // The manifest itself: an edit rewrites build.ninja through the emit edge.
    let mut text = std::fs::read_to_string(d.join(name)).expect("read");
    text.push_str("# edited\n");
    std::fs::write(d.join(name), text).expect("write");
    assert!(run(&[]).contains("vtex build --emit ninja"));
    assert!(!d.join("PWNED").exists());
}
