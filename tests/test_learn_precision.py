"""The network's arithmetic: flags set inside, restored after; tf32 refused off GPUs."""
import pytest
import torch

from pansharp_cli.errors import UsageError
from pansharp_cli.learn.precision import arithmetic, check


def _flags():
    return torch.backends.cudnn.conv.fp32_precision, torch.backends.cuda.matmul.fp32_precision


def test_fp32_is_ieee_inside_and_the_flags_are_restored():
    before = _flags()
    with arithmetic("fp32", "cpu"):
        assert _flags() == ("ieee", "ieee")
        assert not torch.is_autocast_enabled("cpu")
    assert _flags() == before


def test_bf16_autocasts_the_network_and_restores_on_error():
    before = _flags()
    conv = torch.nn.Conv2d(2, 3, 3)
    with pytest.raises(RuntimeError, match="inside"):
        with arithmetic("bf16", "cpu"):
            assert conv(torch.randn(1, 2, 8, 8)).dtype == torch.bfloat16
            raise RuntimeError("inside")
    assert _flags() == before and conv(torch.randn(1, 2, 8, 8)).dtype == torch.float32


def test_tf32_is_refused_off_a_gpu_and_unknown_names_are_named():
    with pytest.raises(UsageError, match="tf32 is a GPU format.*runs on cpu"):
        check("tf32", "cpu")
    with pytest.raises(UsageError, match="unknown precision 'fp16'"):
        check("fp16", "cpu")
    check("bf16", "cpu")


def test_infer_refuses_tf32_on_cpu_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from conftest import make_pair
    from pansharp_cli.cli import app
    ms, pan = make_pair(tmp_path / "s", size=64)
    out = tmp_path / "o.tif"
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--precision", "tf32",
                                 "--device", "cpu", "--method", "model"])
    assert r.exit_code != 0 and "tf32 is a GPU format" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_older_torch_uses_the_allow_tf32_flags(monkeypatch):
    from types import SimpleNamespace

    from pansharp_cli.learn import precision
    conv, matmul = SimpleNamespace(allow_tf32=True), SimpleNamespace(allow_tf32=False)
    monkeypatch.setattr(precision, "_flag_owners", lambda: ((conv, "allow_tf32"), (matmul, "allow_tf32")))
    with precision.arithmetic("fp32", "cpu"):
        assert (conv.allow_tf32, matmul.allow_tf32) == (False, False)
    assert (conv.allow_tf32, matmul.allow_tf32) == (True, False)
    monkeypatch.setattr(precision, "check", lambda p, d: None)  # tf32 itself needs a GPU
    with precision.arithmetic("tf32", "cpu"):
        assert (conv.allow_tf32, matmul.allow_tf32) == (True, True)
    assert (conv.allow_tf32, matmul.allow_tf32) == (True, False)


def test_bf16_speed_is_told_from_the_cpu_flags(tmp_path, monkeypatch):
    from pansharp_cli.learn import precision

    info = tmp_path / "cpuinfo"
    info.write_text("processor : 0\nflags : fpu sse avx2 fma\n")
    assert precision.cpu_bf16_fast(info) is False
    info.write_text("flags : fpu avx512f avx512_bf16 amx_tile amx_bf16\n")
    assert precision.cpu_bf16_fast(info) is True
    assert precision.cpu_bf16_fast(tmp_path / "none") is None
    monkeypatch.setattr(precision, "cpu_bf16_fast", lambda: False)
    (note,) = precision.notes("bf16", "cpu")
    assert "emulated" in note and "6.5x slower" in note and "AMX" in note
    assert precision.notes("fp32", "cpu") == []


def test_infer_bf16_on_a_cpu_without_bf16_says_so(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from pansharp_cli.learn import precision
    from pansharp_cli.cli import app

    from conftest import make_pair

    monkeypatch.setattr(precision, "cpu_bf16_fast", lambda: False)
    ms, pan = make_pair(tmp_path / "s")
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"),
                                 "--precision", "bf16", "--device", "cpu", "--method", "model"])
    assert r.exit_code == 0, r.stderr
    assert any(ln.startswith("note: --precision bf16") and "emulated" in ln for ln in r.stderr.splitlines())


def test_precision_auto_is_bf16_only_where_the_hardware_does_bfloat16(tmp_path):
    from pansharp_cli.learn import precision

    info = tmp_path / "cpuinfo"
    info.write_text("flags : fpu sse avx2 fma\n")
    chosen, why = precision.resolve("auto", "cpu", info)
    assert chosen == "fp32" and why.startswith("--precision auto: fp32") and "emulated" in why
    info.write_text("flags : fpu avx512f avx512_bf16 amx_tile amx_bf16\n")
    chosen, why = precision.resolve("auto", "cpu", info)
    assert chosen == "bf16" and "AMX-BF16 or AVX512-BF16" in why
    assert precision.resolve("fp32", "cpu", info) == ("fp32", None)  # the others stand for themselves


def test_infer_precision_auto_names_its_choice_and_records_it(tmp_path, monkeypatch):
    import rasterio
    from typer.testing import CliRunner

    from pansharp_cli.learn import precision
    from pansharp_cli.cli import app

    from conftest import make_pair

    monkeypatch.setattr(precision, "cpu_bf16_fast", lambda *a: False)
    ms, pan = make_pair(tmp_path / "s")
    out = tmp_path / "f.tif"
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--precision", "auto",
                                 "--device", "cpu", "--method", "model"])
    assert r.exit_code == 0, r.stderr
    assert any(ln.startswith("note: --precision auto: fp32") for ln in r.stderr.splitlines()), r.stderr
    with rasterio.open(out) as ds:
        assert ds.tags()["PANSHARP_PRECISION"] == "fp32"
    bad = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "g.tif"),
                                   "--precision", "auto", "--method", "gs"])
    assert bad.exit_code == 2 and "runs a trained network" in bad.stderr


@pytest.fixture
def fresh_layout(monkeypatch):
    from pansharp_cli.learn import precision

    precision.training_layout.cache_clear()
    yield monkeypatch
    precision.training_layout.cache_clear()


@pytest.mark.parametrize("capability, layout", [("AVX2", "nchw"), ("DEFAULT", "nchw"),
                                                ("AVX512", "channels_last")])
def test_training_layout_follows_the_cpu_and_the_environment_overrides_it(fresh_layout, capability, layout):
    from pansharp_cli.learn import precision

    fresh_layout.delenv(precision.LAYOUT_ENV, raising=False)
    fresh_layout.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    assert precision.training_layout() == layout
    precision.training_layout.cache_clear()
    fresh_layout.setenv(precision.LAYOUT_ENV, "channels_last")
    assert precision.training_layout() == "channels_last"
    precision.training_layout.cache_clear()
    fresh_layout.setenv(precision.LAYOUT_ENV, "nhwc")
    with pytest.raises(UsageError, match="PANSHARP_TRAIN_LAYOUT='nhwc': choose from channels_last, nchw"):
        precision.training_layout()


def test_nchw_applies_only_to_learning_on_a_cpu(fresh_layout):
    from pansharp_cli.learn import precision

    fresh_layout.setenv(precision.LAYOUT_ENV, "nchw")
    cpu = torch.device("cpu")
    assert precision.memory_format(cpu) == torch.contiguous_format
    with torch.no_grad():
        assert precision.memory_format(cpu) == torch.channels_last
    assert precision.memory_format(torch.device("cuda")) == torch.channels_last


def test_both_layouts_learn_the_same_gradients(fresh_layout):
    # The layout changes where the numbers sit in memory, not what is computed.
    from pansharp_cli.learn import precision
    from pansharp_cli.learn.nets import PanNet, PanNetConfig

    grads = {}
    for layout in precision.LAYOUTS:
        precision.training_layout.cache_clear()
        fresh_layout.setenv(precision.LAYOUT_ENV, layout)
        torch.manual_seed(0)
        net = PanNet(PanNetConfig(bands=3, highpass=13))
        ms, pan = torch.rand(2, 3, 16, 16), torch.rand(2, 1, 64, 64)
        net(ms, pan).square().mean().backward()
        grads[layout] = torch.cat([p.grad.flatten() for p in net.parameters()])
    torch.testing.assert_close(grads["nchw"], grads["channels_last"], rtol=1e-4, atol=1e-7)


def test_bf16_learning_runs_the_network_alone_in_bf16():
    # The network's convolutions in bfloat16, its output and everything after it in float32,
    # and the gradients close to fp32's (bf16 keeps 8 bits of mantissa: a few per cent).
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.learn.precision import learning_network

    torch.manual_seed(0)
    net = PanNet(PanNetConfig(bands=3, highpass=13))
    ms, pan = torch.rand(2, 3, 16, 16), torch.rand(2, 1, 64, 64)
    assert learning_network(net, "fp32", "cpu") is net
    seen = []
    hook = net.head[0].register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    grads = {}
    for precision in ("fp32", "bf16"):
        net.zero_grad()
        out = learning_network(net, precision, "cpu")(ms, pan)
        assert out.dtype == torch.float32
        loss = (out - ms.mean()).square().mean()
        assert loss.dtype == torch.float32
        loss.backward()
        grads[precision] = torch.cat([p.grad.flatten() for p in net.parameters()])
        assert all(p.grad.dtype == torch.float32 for p in net.parameters())
    hook.remove()
    assert seen == [torch.float32, torch.bfloat16]
    rel = (grads["bf16"] - grads["fp32"]).norm() / grads["fp32"].norm()
    assert 0 < rel < 0.05


def test_an_unknown_learning_precision_is_refused_by_name():
    from pansharp_cli.learn.adapt import AdaptOptions
    from pansharp_cli.learn.precision import learning_network

    with pytest.raises(UsageError, match="learning precision 'tf32'"):
        learning_network(torch.nn.Identity(), "tf32", "cpu")
    with pytest.raises(UsageError, match="learning precision 'fp16'"):
        AdaptOptions(precision="fp16")


def test_bf16_learning_is_channels_last_unless_the_environment_says(fresh_layout):
    from pansharp_cli.learn import precision

    cpu = torch.device("cpu")
    fresh_layout.setenv(precision.LAYOUT_ENV, "nchw")
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert precision.memory_format(cpu) == torch.contiguous_format  # told: obeyed
    fresh_layout.delenv(precision.LAYOUT_ENV)
    fresh_layout.setattr(precision.torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    precision.training_layout.cache_clear()
    assert precision.memory_format(cpu) == torch.contiguous_format  # fp32 learning on AVX2: NCHW
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert precision.memory_format(cpu) == torch.channels_last
