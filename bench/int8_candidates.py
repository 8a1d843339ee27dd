"""Int8 for MineCLIP's image tower on CPUs without fast bf16: the candidate libraries side by side.

    python -m bench.int8_candidates            # writes bench/results/int8_candidates.json
    python -m bench.int8_candidates --quick    # fewer rounds and frames

Issue 28 asks for int8 from a maintained library, chosen by measuring the candidates in one run:
torch's own dynamic quantization (deprecated, the baseline), torchao's int8 dynamic-activation /
int8-weight config, ONNX Runtime (the exported tower, fp32 and dynamically quantized) and
OpenVINO (fp32, and int8 quantized by NNCF on a few real frames). Each candidate replaces the
served image towers of a full-size MineCLIP engine (synthetic weights: weights do not change
speed, and the deviation is measured against the same weights in fp32), so its fidelity is that
of whole maps and rewards through the service's own scoring:

* against the goldens' 5 reference frames: every vocabulary probability, the target maps and the
  rewards (the bounds bf16 is held to);
* against fp32 on the 36 shipped MineDojo frames × cow / pig / sheep.

Speed: batch ``--batch`` frames per call on ``--threads`` threads, per-call wall time in
alternating rounds (``bench.run.interleaved``) and the process's CPU time per call, which holds
up better than wall time while other processes share the cores. Only ratios to fp32 in the same
run mean anything. The optional runtimes are imported only here (``pip install torchao
onnxruntime onnx onnxscript openvino nncf``); a candidate whose library is missing is reported as
such, not skipped silently.
"""

from __future__ import annotations

import argparse
import copy
import json
import signal
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from bench.machine import load_average, machine_facts
from bench.run import RESULTS, interleaved
from reward_service.backends.mineclip import place
from reward_service.engine import RewardEngine, RewardOptions
from reward_service.models.checkpoint import LoadedModel
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.int8 import export_towers
from reward_service.models.preprocess import preprocess
from reward_service.models.synthetic import synthetic_model
from reward_service.rewards.confidence import score_vocabulary

REPO = Path(__file__).resolve().parents[1]
GOLDEN_DIR = REPO / "tests" / "data" / "mineclip_reference"  # read as data
FRAMES_DIR = REPO / "tests" / "data" / "frames"
TARGETS = ("cow", "pig", "sheep")
EXTRA = ("mooshroom",)  # the goldens' vocabulary has it beside the default one
# Frames per towers call in the fp32 comparison: OpenVINO's NNCF-quantized model answered a
# 32-frame call with CLS features of the wrong shape (issue 28's run); the speed figures are at
# batch 4, so fidelity is measured at the batch the speed is.
CHUNK_FRAMES = 4
Towers = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def shipped_frames(limit: int | None = None) -> np.ndarray:
    import cv2

    names = sorted(FRAMES_DIR.rglob("*.png"))[:limit]
    return np.stack([cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in names])


def numpy_towers(run: Callable[[np.ndarray], list[np.ndarray]]) -> Towers:
    """A runtime's session as the image towers: pixels [B, 3, 160, 256] → (CLS, patches)."""

    def towers(pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cls, patches = run(np.ascontiguousarray(pixels.float().numpy()))
        return torch.from_numpy(np.asarray(cls)), torch.from_numpy(np.asarray(patches))

    return towers


def build_candidates(
    towers: torch.nn.Module, calibration: torch.Tensor, threads: int, workdir: Path
) -> tuple[dict[str, Towers], dict[str, str]]:
    """Every candidate that builds here, and why the others did not."""
    built: dict[str, Towers] = {"torch fp32": towers}
    failed: dict[str, str] = {}

    def attempt(name: str, make: Callable[[], Towers]) -> None:
        started = time.perf_counter()
        try:
            built[name] = make()
            print(f"built {name} in {time.perf_counter() - started:.0f} s", flush=True)
        except Exception as exc:  # a missing or failing library is a result, reported as such
            failed[name] = f"{exc.__class__.__name__}: {str(exc)[:300]}"
            print(f"{name}: {failed[name]}", flush=True)

    def torch_dynamic() -> Towers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its deprecation notice: it is the baseline here
            return torch.ao.quantization.quantize_dynamic(
                copy.deepcopy(towers), {torch.nn.Linear}, dtype=torch.qint8
            )

    def torchao_int8() -> Towers:
        from torchao.quantization import Int8DynamicActivationInt8WeightConfig, quantize_

        model = copy.deepcopy(towers)
        quantize_(model, Int8DynamicActivationInt8WeightConfig())
        return model

    onnx_path = workdir / "towers.onnx"

    def export() -> None:
        if not onnx_path.exists():
            export_towers(towers, onnx_path, (calibration.shape[2], calibration.shape[3]))

    def ort_session(path: Path) -> Towers:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        return numpy_towers(lambda x: session.run(None, {"pixels": x}))

    def ort_fp32() -> Towers:
        export()
        return ort_session(onnx_path)

    def ort_int8() -> Towers:
        from onnxruntime.quantization import QuantType, quantize_dynamic

        export()
        quantized = workdir / "towers-int8.onnx"
        quantize_dynamic(str(onnx_path), str(quantized), weight_type=QuantType.QInt8)
        return ort_session(quantized)

    def ov_compiled(model: object) -> Towers:
        import openvino as ov

        config = {"INFERENCE_PRECISION_HINT": "f32", "INFERENCE_NUM_THREADS": threads}
        compiled = ov.Core().compile_model(model, "CPU", config)
        return numpy_towers(lambda x: list(compiled(x).values()))

    def ov_fp32() -> Towers:
        import openvino as ov

        export()
        return ov_compiled(ov.convert_model(str(onnx_path)))

    def ov_int8() -> Towers:
        import nncf
        import openvino as ov

        export()
        model = ov.convert_model(str(onnx_path))
        dataset = nncf.Dataset([calibration[i : i + 1].numpy() for i in range(len(calibration))])
        quantized = nncf.quantize(
            model, dataset, model_type=nncf.ModelType.TRANSFORMER, subset_size=len(calibration)
        )
        return ov_compiled(quantized)

    attempt("torch dynamic int8 (deprecated)", torch_dynamic)
    attempt("torchao int8 dynamic", torchao_int8)
    attempt("onnxruntime fp32", ort_fp32)
    attempt("onnxruntime int8 dynamic", ort_int8)
    attempt("openvino fp32", ov_fp32)
    attempt("openvino int8 (nncf, calibrated)", ov_int8)
    return built, failed


def fidelity(
    engine: RewardEngine, towers: Towers, reference: dict, golden: dict, meta: dict
) -> dict:
    """The candidate served: maps and rewards against the goldens and against fp32."""
    engine.backend.image_towers = towers
    features = engine.encode_frames(golden["frames_uint8"].transpose(0, 2, 3, 1))
    probs = score_vocabulary(
        features.patch_features,
        engine.text.vocabulary_features(list(meta["vocab"])),
        engine.backend.logit_scale,
    ).probs.numpy()
    worst_map = worst_reward = 0.0
    for row, target in enumerate(meta["targets"]):
        result = engine.score(features, [target] * len(probs), RewardOptions(extra_words=EXTRA))
        worst_map = max(
            worst_map, float(np.abs(result.maps - golden["target_prob_maps"][row]).max())
        )
        delta = np.abs(result.rewards - golden["focal_reward_gaussian_plain"][row])
        worst_reward = max(worst_reward, float(delta.max()))
    fp32_map = fp32_reward = 0.0
    frames = reference["frames"]
    for start in range(0, len(frames), CHUNK_FRAMES):
        rows = slice(start, start + CHUNK_FRAMES)
        shipped = engine.encode_frames(frames[rows])
        for target in TARGETS:
            result = engine.score(shipped, [target] * len(shipped), RewardOptions())
            fp32_map = max(
                fp32_map, float(np.abs(result.maps - reference[target].maps[rows]).max())
            )
            fp32_reward = max(
                fp32_reward, float(np.abs(result.rewards - reference[target].rewards[rows]).max())
            )
    return {
        "goldens_max_abs_vocabulary_probability": float(
            np.abs(probs - golden["patch_probs"]).max()
        ),
        "goldens_max_abs_target_map": worst_map,
        "goldens_max_abs_reward": worst_reward,
        "fp32_max_abs_map": fp32_map,
        "fp32_max_abs_reward": fp32_reward,
        "fp32_frames": len(frames),
    }


def cpu_seconds_per_call(fn: Callable[[], object], calls: int) -> float:
    """The process's CPU time per call (every thread of it), after one warm-up call."""
    fn()
    started = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - started) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--threads", type=int, default=min(2, torch.get_num_threads()))
    parser.add_argument("--seconds", type=float, default=None, help="wall time of the rounds")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="text-feature cache (default: a new one)"
    )
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a timeout still runs `finally`
    load_before = load_average()
    args.seconds = args.seconds or (10.0 if args.quick else 40.0)
    torch.set_num_threads(args.threads)

    loaded = LoadedModel(synthetic_model(MINECLIP_ATTN), "synthetic", "synthetic:0", "synthetic:0")
    cache = args.cache_dir or Path(tempfile.mkdtemp()) / "text"
    engine = RewardEngine(place(loaded), cache_dir=cache)
    fp32_towers = engine.backend.image_towers
    frames = shipped_frames(8 if args.quick else None)
    calibration = preprocess(torch.from_numpy(frames[::4][:8]), (160, 256), torch.device("cpu"))
    workdir = Path(tempfile.mkdtemp(prefix="bench-int8-"))
    candidates, failed = build_candidates(fp32_towers, calibration, args.threads, workdir)

    with np.load(GOLDEN_DIR / "golden.npz") as archive:
        golden = {name: archive[name] for name in archive.files}
    meta = json.loads((GOLDEN_DIR / "golden.json").read_text())
    print("fp32 reference (text ensembles of the vocabulary, cold) ...", flush=True)
    features = engine.encode_frames(frames)
    reference: dict = {"frames": frames}
    for target in TARGETS:
        reference[target] = engine.score(features, [target] * len(frames), RewardOptions())

    rows: dict[str, dict] = {}
    for name, towers in candidates.items():
        print(f"fidelity: {name} ...", flush=True)
        rows[name] = {"fidelity": fidelity(engine, towers, reference, golden, meta)}
    engine.backend.image_towers = fp32_towers

    pixels = preprocess(torch.from_numpy(frames[: args.batch]), (160, 256), torch.device("cpu"))
    calls = {
        name: (lambda t=towers: torch.inference_mode()(t)(pixels))
        for name, towers in candidates.items()
    }
    print("speed: alternating rounds ...", flush=True)
    durations = interleaved(calls, args.seconds, min_rounds=4)
    for name in candidates:
        rows[name]["wall_ms_median"] = statistics.median(durations[name]) * 1000
        rows[name]["speedup_vs_fp32_wall"] = statistics.median(
            base / mine for base, mine in zip(durations["torch fp32"], durations[name], strict=True)
        )
    print("speed: CPU time per call ...", flush=True)
    cpu = {name: cpu_seconds_per_call(fn, 2 if args.quick else 4) for name, fn in calls.items()}
    for name in candidates:
        rows[name]["cpu_ms_per_call"] = cpu[name] * 1000
        rows[name]["speedup_vs_fp32_cpu"] = cpu["torch fp32"] / cpu[name]
        fid = rows[name]["fidelity"]
        print(
            f"{name:36s} wall x{rows[name]['speedup_vs_fp32_wall']:.2f}  "
            f"cpu x{rows[name]['speedup_vs_fp32_cpu']:.2f}  max|dp| vs fp32 "
            f"{fid['fp32_max_abs_map']:.2e}  vs goldens {fid['goldens_max_abs_target_map']:.2e}",
            flush=True,
        )
    report = {
        "what": "MineCLIP image towers (synthetic weights) per int8 candidate; ratios to torch "
        "fp32 in the same run; fidelity of whole maps and rewards",
        "machine": machine_facts("cpu", args.threads),
        "load_before": load_before,
        "load_after": load_average(),
        "batch": args.batch,
        "candidates": rows,
        "not_built": failed,
        "versions": library_versions(),
    }
    args.output.mkdir(parents=True, exist_ok=True)
    path = args.output / "int8_candidates.json"
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


def library_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("torch", "torchao", "onnxruntime", "onnx", "openvino", "nncf"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


if __name__ == "__main__":
    main()
