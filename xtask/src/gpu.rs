//! The CUDA tasks (docs/GPU.md):
//!
//! - `cuda-setup`: installs the CUDA build toolchain from PyPI (scripts/cuda-toolchain.sh).
//! - `cuda-check`: `cargo build --release --workspace --all-targets --features cuda
//!   --target-dir target/cuda` (library, binaries, test and bench binaries) with that toolchain,
//!   failing loudly when it does not build, then `cuda-emulate`.
//! - `cuda-emulate`: the CUDA kernels run on the CPU through xtask/gpu/emu/cuda_emu.h against
//!   direct references (logic only: no PTX, driver or timing).
//! - `gpu-check`: the half that runs here: the CUDA build, then one folder (target/gpu-check/,
//!   at most 64 MiB) holding the stripped `radfuse`, the custom-op test binaries, the two bench
//!   binaries and a small synthetic prepared set at full 1152x1152 resolution (xz-compressed),
//!   and xtask/gpu/gpu_check.py, the half that runs on the GPU machine (no Rust there).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};

/// The one CUDA build command: every CUDA task uses exactly these arguments, so candle-kernels'
/// nvcc step (about 20 minutes on 2 cores) runs once and stays cached. Its own target folder:
/// in target/release the CUDA `radfuse` would replace the CPU one, which then no longer starts
/// on a machine without the driver library until a plain build relinks it.
const CUDA_BUILD: &[&str] = &[
    "build",
    "--release",
    "--locked",
    "--workspace",
    "--all-targets",
    "--features",
    "cuda",
    "--target-dir",
    "target/cuda",
];

/// What travels to the GPU machine: 64 MiB (the device tool's limit).
const MAX_PACK_BYTES: u64 = 64 << 20;

/// The toolchain folder: `$RADFUSE_CUDA_ROOT`, else `.cuda/` in the workspace.
fn toolchain_root() -> PathBuf {
    std::env::var_os("RADFUSE_CUDA_ROOT").map(PathBuf::from).unwrap_or_else(|| crate::workspace_root().join(".cuda"))
}

/// The build environment: `<root>/cuda.env` (written by scripts/cuda-toolchain.sh) plus its
/// `bin/` first on PATH; without that file, the caller's environment when it has nvcc and
/// CUDA_COMPUTE_CAP; otherwise an error saying what to run.
fn cuda_env() -> Result<Vec<(String, String)>> {
    let file = toolchain_root().join("cuda.env");
    if let Ok(text) = std::fs::read_to_string(&file) {
        let mut env = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((k, v)) = line.split_once('=') else {
                bail!("{}:{}: expected KEY=VALUE, got {line:?}", file.display(), n + 1);
            };
            env.push((k.to_string(), v.to_string()));
        }
        let home = env
            .iter()
            .find(|(k, _)| k == "CUDA_HOME")
            .map(|(_, v)| v.clone())
            .with_context(|| format!("{}: no CUDA_HOME line", file.display()))?;
        let path = std::env::var("PATH").unwrap_or_default();
        env.push(("PATH".into(), format!("{home}/bin:{path}")));
        return Ok(env);
    }
    let has_nvcc = std::env::var_os("NVCC").is_some()
        || std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()).any(|d| d.join("nvcc").is_file());
    if has_nvcc && std::env::var_os("CUDA_COMPUTE_CAP").is_some() {
        return Ok(Vec::new());
    }
    bail!(
        "no CUDA toolchain: {} is missing and nvcc/CUDA_COMPUTE_CAP are not set; run \
         `cargo xtask cuda-setup` (scripts/cuda-toolchain.sh) first (docs/GPU.md)",
        file.display()
    )
}

/// The toolchain's runtime libraries and the no-GPU driver stub, for running CUDA-built binaries
/// on this machine (they fail cleanly on the first CUDA call).
fn no_gpu_library_path() -> Result<String> {
    let env = cuda_env()?;
    let home = env
        .iter()
        .find(|(k, _)| k == "CUDA_HOME")
        .map(|(_, v)| PathBuf::from(v))
        .context("the CUDA tasks need the toolchain of `cargo xtask cuda-setup` here")?;
    let stub = toolchain_root().join("no-gpu");
    Ok(format!("{}:{}", home.join("lib").display(), stub.display()))
}

/// One executable the build produced.
struct Artifact {
    package: String,
    kind: String,
    /// Built with the test harness (`--all-targets` also builds each binary's unit tests).
    test: bool,
    name: String,
    path: PathBuf,
}

/// Runs [`CUDA_BUILD`]; with `collect`, returns the executables (from cargo's JSON messages).
fn cuda_build(collect: bool) -> Result<Vec<Artifact>> {
    let env = cuda_env()?;
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(crate::workspace_root()).args(CUDA_BUILD);
    if collect {
        cmd.arg("--message-format=json-render-diagnostics").stdout(Stdio::piped());
    }
    for (k, v) in &env {
        cmd.env(k, v);
    }
    println!("$ cargo {}", CUDA_BUILD.join(" "));
    let started = Instant::now();
    let out = cmd.spawn().context("starting cargo")?.wait_with_output()?;
    if !out.status.success() {
        bail!(
            "CUDA BUILD FAILED: `cargo {}` exited with {} after {:.0} s (see the errors above)",
            CUDA_BUILD.join(" "),
            out.status,
            started.elapsed().as_secs_f64()
        );
    }
    println!("CUDA build OK in {:.0} s", started.elapsed().as_secs_f64());
    let mut artifacts = Vec::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Ok(msg) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if msg["reason"] != "compiler-artifact" {
            continue;
        }
        let Some(exe) = msg["executable"].as_str() else {
            continue;
        };
        // The workspace folder of the package (crates/<name>/Cargo.toml; names match folders).
        let package = Path::new(msg["manifest_path"].as_str().unwrap_or_default())
            .parent()
            .and_then(|d| d.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        artifacts.push(Artifact {
            package,
            kind: msg["target"]["kind"][0].as_str().unwrap_or_default().to_string(),
            test: msg["profile"]["test"].as_bool().unwrap_or(false),
            name: msg["target"]["name"].as_str().unwrap_or_default().to_string(),
            path: PathBuf::from(exe),
        });
    }
    Ok(artifacts)
}

/// `cargo xtask cuda-setup`.
pub fn setup(_args: &[String]) -> Result<()> {
    let script = crate::workspace_root().join("scripts/cuda-toolchain.sh");
    crate::run_checked(Command::new("bash").arg(&script)).context("scripts/cuda-toolchain.sh")
}

/// `cargo xtask cuda-check [--no-emulate]`.
pub fn check(args: &[String]) -> Result<()> {
    cuda_build(false)?;
    if !args.iter().any(|a| a == "--no-emulate") {
        emulate(&[])?;
    }
    println!("cuda-check: OK");
    Ok(())
}

/// `cargo xtask cuda-emulate`: compiles and runs xtask/gpu/emu/check_kernels.cpp.
pub fn emulate(_args: &[String]) -> Result<()> {
    let root = crate::workspace_root();
    let out = root.join("target/cuda-emulate");
    std::fs::create_dir_all(&out)?;
    let cxx = std::env::var("CXX").unwrap_or_else(|_| "g++".into());
    let exe = out.join("check_kernels");
    let mut compile = Command::new(&cxx);
    compile
        .current_dir(&root)
        .args(["-std=c++20", "-O2", "-pthread", "-ffp-contract=off", "-w"])
        .args(["-Ixtask/gpu/emu", "-Icrates/fusion-net/src/cuda", "-Icrates/rpn-obb/src/cuda"])
        .arg("xtask/gpu/emu/check_kernels.cpp")
        .arg("-o")
        .arg(&exe);
    println!("$ {cxx} -std=c++20 ... xtask/gpu/emu/check_kernels.cpp");
    crate::run_checked(&mut compile)
        .with_context(|| format!("compiling the kernel emulation with {cxx} (needs C++20)"))?;
    let started = Instant::now();
    crate::run_checked(&mut Command::new(&exe))
        .context("CUDA KERNEL EMULATION FAILED: a kernel disagrees with its reference (lines marked FAIL above)")?;
    println!("cuda-emulate: OK in {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn find<'a>(artifacts: &'a [Artifact], package: &str, kind: &str, name: &str) -> Result<&'a Artifact> {
    artifacts
        .iter()
        .rev()
        .find(|a| a.package == package && a.kind == kind && a.name == name && (kind != "bin" || !a.test))
        .with_context(|| format!("the CUDA build produced no {kind} `{name}` of {package}"))
}

fn dir_size(path: &Path) -> Result<u64> {
    let mut total = 0;
    for entry in std::fs::read_dir(path)? {
        let entry = entry?;
        let meta = entry.metadata()?;
        total += if meta.is_dir() { dir_size(&entry.path())? } else { meta.len() };
    }
    Ok(total)
}

/// `cargo xtask gpu-check [--frames N] [--sequences N]`: builds and packs target/gpu-check/.
pub fn pack(args: &[String]) -> Result<()> {
    let value = |flag: &str, default: usize| -> Result<usize> {
        match args.iter().position(|a| a == flag) {
            Some(i) => args
                .get(i + 1)
                .with_context(|| format!("{flag} needs a value"))?
                .parse()
                .with_context(|| format!("{flag}: expected a number")),
            None => Ok(default),
        }
    };
    // Six sequences cover every weather and split of the generator; three frames each keep the
    // pack small (each 1152x1152 frame is 5.3 MB prepared, about 0.7 MB compressed).
    let sequences = value("--sequences", 6)?;
    let frames = value("--frames", 3)?;
    let root = crate::workspace_root();
    let artifacts = cuda_build(true)?;
    let wanted = [
        ("radfuse", find(&artifacts, "cli", "bin", "radfuse")?),
        ("depthwise_device", find(&artifacts, "fusion-net", "test", "depthwise_device")?),
        ("roi_align_device", find(&artifacts, "rpn-obb", "test", "roi_align_device")?),
        ("bench_depthwise", find(&artifacts, "fusion-net", "bench", "depthwise")?),
        ("bench_rpn_obb", find(&artifacts, "rpn-obb", "bench", "rpn_obb")?),
    ];
    let out = root.join("target/gpu-check");
    let stage = root.join("target/gpu-check-stage");
    for dir in [&out, &stage] {
        if dir.exists() {
            std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
        }
    }
    let bundle = stage.join("bundle");
    std::fs::create_dir_all(bundle.join("bin"))?;
    std::fs::create_dir_all(&out)?;
    let mut files = serde_json::Map::new();
    for (name, art) in wanted {
        let dst = bundle.join("bin").join(name);
        std::fs::copy(&art.path, &dst).with_context(|| format!("copying {}", art.path.display()))?;
        // Debug info is most of each binary's size (line tables); symbols stay for backtraces.
        crate::run_checked(Command::new("strip").arg("--strip-debug").arg(&dst))
            .context("strip (binutils) is needed to fit the pack in 64 MiB")?;
        let size = std::fs::metadata(&dst)?.len();
        println!("packed {name}: {:.1} MiB (from {})", size as f64 / 1048576.0, art.path.display());
        files.insert(name.into(), serde_json::json!({ "bytes": size, "from": art.path }));
    }

    // The synthetic set, made by the packed binary itself (a CPU smoke test of it here).
    let bin = bundle.join("bin/radfuse");
    let lib_path = no_gpu_library_path()?;
    let raw = stage.join("raw");
    let prepared = bundle.join("data/prepared");
    let radfuse = |a: &[&str]| -> Result<()> {
        println!("$ radfuse {}", a.join(" "));
        crate::run_checked(Command::new(&bin).args(a).env("LD_LIBRARY_PATH", &lib_path).stdout(Stdio::null()))
            .with_context(|| format!("radfuse {}", a.join(" ")))
    };
    let (seq_s, frames_s) = (sequences.to_string(), frames.to_string());
    let raw_s = raw.to_string_lossy().into_owned();
    let prepared_s = prepared.to_string_lossy().into_owned();
    radfuse(&["synth", "--out", &raw_s, "--sequences", &seq_s, "--frames", &frames_s, "--synced-lidar-only"])?;
    radfuse(&["prepare", "--radiate", &raw_s, "--out", &prepared_s])?;

    let commit = Command::new("git")
        .current_dir(&root)
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    let dirty = Command::new("git")
        .current_dir(&root)
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .map(|o| !o.stdout.is_empty())
        .unwrap_or(true);
    let env: serde_json::Map<String, serde_json::Value> = cuda_env()?
        .into_iter()
        .filter(|(k, _)| k == "CUDA_COMPUTE_CAP" || k == "CUDARC_CUDA_VERSION")
        .map(|(k, v)| (k, serde_json::Value::String(v)))
        .collect();
    let manifest = serde_json::json!({
        "commit": commit,
        "dirty": dirty,
        "build": CUDA_BUILD.join(" "),
        "cuda": env,
        "binaries": files,
        "data": { "sequences": sequences, "frames_per_sequence": frames, "resolution": "1152x1152" },
    });
    std::fs::write(bundle.join("manifest.json"), serde_json::to_string_pretty(&manifest)?)?;

    println!("$ tar -cJf target/gpu-check/bundle.tar.xz bundle");
    let started = Instant::now();
    crate::run_checked(
        Command::new("tar")
            .env("XZ_OPT", "-6 -T0")
            .arg("-cJf")
            .arg(out.join("bundle.tar.xz"))
            .arg("-C")
            .arg(&stage)
            .arg("bundle"),
    )
    .context("tar -J (needs xz)")?;
    println!("compressed in {:.0} s", started.elapsed().as_secs_f64());
    std::fs::copy(root.join("xtask/gpu/gpu_check.py"), out.join("gpu_check.py"))?;
    std::fs::copy(bundle.join("manifest.json"), out.join("manifest.json"))?;
    std::fs::remove_dir_all(&stage)?;
    let size = dir_size(&out)?;
    println!("target/gpu-check: {:.1} MiB (limit {} MiB)", size as f64 / 1048576.0, MAX_PACK_BYTES >> 20);
    if size > MAX_PACK_BYTES {
        bail!(
            "target/gpu-check is {:.1} MiB, over the {} MiB that can travel: use fewer --frames",
            size as f64 / 1048576.0,
            MAX_PACK_BYTES >> 20
        );
    }
    println!(
        "ready. On the GPU machine (Python 3 + PyTorch, no Rust): python3 target/gpu-check/gpu_check.py --out DIR\n\
         Here, a CPU dry run of the script's logic: cargo xtask gpu-dry-run"
    );
    Ok(())
}

/// `cargo xtask gpu-dry-run`: runs target/gpu-check/gpu_check.py here in its CPU mode (the CPU
/// test cases, `tiny` training and evaluation on `--device cpu`, no benches), with the
/// toolchain's runtime libraries and the no-GPU driver stub.
pub fn dry_run(args: &[String]) -> Result<()> {
    let root = crate::workspace_root();
    let script = root.join("target/gpu-check/gpu_check.py");
    if !script.is_file() {
        bail!("{} is missing: run `cargo xtask gpu-check` first", script.display());
    }
    let out = root.join("target/gpu-check-dry-run");
    let lib_path = no_gpu_library_path()?;
    crate::run_checked(
        Command::new("python3")
            .arg(&script)
            .args(["--dry-run-cpu", "--out"])
            .arg(&out)
            .args(["--lib-path", &lib_path])
            .args(args),
    )
    .context("gpu_check.py --dry-run-cpu")
}
