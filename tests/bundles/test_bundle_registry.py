"""The registry: listing, pinning, token-protected writes, safe uploads, rollback and hot reload under load."""

import gzip
import io
import shutil
import tarfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bundle_helpers import TOKEN, write_jacobian

from service.bundles.load import BundleNotFound, load_bundle
from service.bundles.registry import (
    EMBEDDED_ROOT,
    BundleUnavailable,
    Registry,
    RegistryError,
    RegistryTokenInvalid,
    RegistryTokenMissing,
    RegistryWritesDisabled,
    UploadRefused,
    natural_key,
    registry_root,
)
from service.estimators.base import JointInputs
from service.robots import get_robot


def tar_of(directory: Path, prefix: str = "", mode: str = "w:gz") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode=mode) as tf:
        for p in sorted(directory.rglob("*")):
            tf.add(p, arcname=prefix + p.relative_to(directory).as_posix(), recursive=False)
    return buf.getvalue()


def tar_with(members: list[tuple[tarfile.TarInfo, bytes | None]]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        for info, data in members:
            if data is not None:
                info.size = len(data)
                tf.addfile(info, io.BytesIO(data))
            else:
                tf.addfile(info)
    return buf.getvalue()


@pytest.fixture
def reg(registry_root) -> Registry:
    return Registry(registry_root, token=TOKEN)


@pytest.fixture
def new_bundle(tmp_path) -> Path:
    return write_jacobian(tmp_path / "staging" / "v3", "v3", 0.01)


def test_natural_sort():
    assert sorted(["v10", "v2", "v1", "v1a"], key=natural_key) == ["v1", "v1a", "v2", "v10"]
    assert sorted(["pfem-1", "dls-1"], key=natural_key) == ["dls-1", "pfem-1"]


def test_list_and_default_is_highest_version(reg, registry_root):
    (registry_root / "README.md").write_text("registry")
    (registry_root / ".hidden").mkdir()
    assert reg.robots() == ["iiwa7"]
    infos = reg.versions("iiwa7")
    assert [v.version for v in infos] == ["v1", "v2", "v10"]
    assert [v.active for v in infos] == [False, False, True]
    assert all(v.valid and v.kind == "jacobian" and v.created for v in infos)
    assert reg.get("iiwa7").version == "v10"
    assert reg.get("iiwa7") is reg.get("iiwa7")  # cached
    assert reg.get("iiwa7", "v2").estimator.damping == 0.05


def test_active_file_pins_default(registry_root):
    (registry_root / "iiwa7" / "ACTIVE").write_text("v2\n")
    reg = Registry(registry_root)
    assert reg.get("iiwa7").version == "v2"
    assert [v.version for v in reg.versions("iiwa7") if v.active] == ["v2"]


def test_active_naming_missing_version(registry_root):
    (registry_root / "iiwa7" / "ACTIVE").write_text("v99\n")
    with pytest.raises(BundleUnavailable, match="ACTIVE names version 'v99', which does not exist"):
        Registry(registry_root).get("iiwa7")


def test_unknown_robot_and_version(reg):
    with pytest.raises(BundleNotFound, match="no model bundles for robot 'ur5'.*iiwa7") as exc:
        reg.get("ur5")
    assert exc.value.http_status == 404
    with pytest.raises(BundleNotFound, match="no model version 'v7'; versions: v1, v2, v10"):
        reg.get("iiwa7", "v7")
    with pytest.raises(RegistryError, match="not allowed"):
        reg.get("iiwa7", "../v1")


def test_invalid_version_listed_not_served(reg, registry_root):
    (registry_root / "iiwa7" / "v10" / "junk.bin").write_bytes(b"x")
    infos = {v.version: v for v in reg.versions("iiwa7")}
    assert not infos["v10"].valid and "junk.bin" in infos["v10"].problem
    assert reg.get("iiwa7").version == "v2"  # highest version that verifies
    with pytest.raises(BundleUnavailable, match="junk.bin") as exc:
        reg.get("iiwa7", "v10")
    assert exc.value.http_status == 503


def test_writes_need_a_configured_token(registry_root, new_bundle):
    reg = Registry(registry_root, token=None)
    for call in (lambda: reg.activate("iiwa7", "v1", TOKEN), lambda: reg.rollback("iiwa7", TOKEN),
                 lambda: reg.upload("iiwa7", "v3", tar_of(new_bundle), TOKEN)):
        with pytest.raises(RegistryWritesDisabled, match="set WRENCH_REGISTRY_TOKEN"):
            call()
    assert not (registry_root / "iiwa7" / "ACTIVE").exists()


def test_wrong_or_missing_token_refused(reg, registry_root, new_bundle):
    with pytest.raises(RegistryTokenMissing) as missing:
        reg.activate("iiwa7", "v1", None)
    assert missing.value.http_status == 401
    with pytest.raises(RegistryTokenInvalid) as wrong:
        reg.upload("iiwa7", "v3", tar_of(new_bundle), "s3cret-tokem")
    assert wrong.value.http_status == 403
    assert not (registry_root / "iiwa7" / "v3").exists()
    assert reg.get("iiwa7").version == "v10"


def test_activate_and_rollback(reg, registry_root):
    assert reg.get("iiwa7").version == "v10"
    held = reg.get("iiwa7")
    info = reg.activate("iiwa7", "v1", TOKEN)
    assert info.active and info.version == "v1"
    assert (registry_root / "iiwa7" / "ACTIVE").read_text() == "v1\n"
    assert reg.get("iiwa7").version == "v1"
    assert held.version == "v10" and held.estimator.damping == 0.2  # a holder keeps its bundle
    reg.activate("iiwa7", "v2", TOKEN)
    assert reg.rollback("iiwa7", TOKEN).version == "v1"
    assert reg.get("iiwa7").version == "v1"
    assert reg.rollback("iiwa7", TOKEN).version == "v10"
    with pytest.raises(RegistryError, match="nothing to roll back to"):
        reg.rollback("iiwa7", TOKEN)
    assert [(e.action, e.version) for e in reg.history("iiwa7")] == [
        ("activate", "v10"), ("activate", "v1"), ("activate", "v2"), ("rollback", "v1"), ("rollback", "v10")]
    # A fresh registry (a restart) serves what ACTIVE says and can still roll back.
    reg.activate("iiwa7", "v2", TOKEN)
    again = Registry(registry_root, token=TOKEN)
    assert again.get("iiwa7").version == "v2"
    assert again.rollback("iiwa7", TOKEN).version == "v10"


def test_activate_unknown_or_broken_version(reg, registry_root):
    with pytest.raises(BundleNotFound):
        reg.activate("iiwa7", "v9", TOKEN)
    (registry_root / "iiwa7" / "v1" / "manifest.json").write_text("{}")
    with pytest.raises(BundleUnavailable):
        reg.activate("iiwa7", "v1", TOKEN)
    assert not (registry_root / "iiwa7" / "ACTIVE").exists()
    assert reg.get("iiwa7").version == "v10"


@pytest.mark.parametrize("prefix, mode", [("", "w:gz"), ("v3/", "w"), ("./", "w:xz")])
def test_upload_ok(reg, registry_root, new_bundle, prefix, mode):
    info = reg.upload("iiwa7", "v3", tar_of(new_bundle, prefix, mode), TOKEN)
    assert info.valid and info.version == "v3" and not info.active
    assert reg.get("iiwa7").version == "v10"  # not active until activated
    b = reg.get("iiwa7", "v3")
    assert b.path == registry_root / "iiwa7" / "v3" and b.estimator.damping == 0.01
    load_bundle(b.path)
    assert [p.name for p in (registry_root / "iiwa7").iterdir() if p.name.startswith(".upload")] == []


def test_upload_directory_mapping_and_activate(reg, new_bundle):
    reg.upload("iiwa7", "v3", new_bundle, TOKEN, activate=True)
    assert reg.get("iiwa7").version == "v3"
    files = {p.name: p.read_bytes() for p in new_bundle.iterdir()}
    reg.upload("iiwa7", "v4", {k: v.replace(b'"v3"', b'"v4"') for k, v in files.items()}, TOKEN)
    assert reg.get("iiwa7", "v4").version == "v4"


def test_upload_existing_version_refused(reg, registry_root, new_bundle):
    with pytest.raises(UploadRefused, match="already exists") as exc:
        reg.upload("iiwa7", "v1", tar_of(new_bundle), TOKEN)
    assert exc.value.http_status == 409


def test_upload_version_mismatch_refused(reg, registry_root, new_bundle):
    with pytest.raises(UploadRefused, match="manifest says version 'v3'"):
        reg.upload("iiwa7", "v5", tar_of(new_bundle), TOKEN)
    assert not (registry_root / "iiwa7" / "v5").exists()


def _entries(registry_root):
    return sorted(p.name for p in (registry_root / "iiwa7").iterdir() if p.name != ".lock")


def _assert_unchanged(reg, registry_root, before):
    assert _entries(registry_root) == before
    assert reg.get("iiwa7").version == "v10"
    assert reg.get("iiwa7").estimator.estimate(JointInputs.build(get_robot("iiwa7"), np.zeros(7), tau=np.zeros(7)))


@pytest.mark.parametrize("make, pattern", [
    (lambda b: b"\x1f\x8b garbage that is not a tar", "not a readable tar archive"),
    (lambda b: tar_of(b)[: len(tar_of(b)) // 2], "not a readable tar archive"),
    (lambda b: b"", "not a readable tar archive"),
    (lambda b: tar_with([(tarfile.TarInfo("README.md"), b"no manifest")]), "no manifest.json"),
])
def test_corrupt_upload_refused_previous_serves(reg, registry_root, new_bundle, make, pattern):
    reg.get("iiwa7")
    before = _entries(registry_root)
    with pytest.raises(UploadRefused, match=pattern) as exc:
        reg.upload("iiwa7", "v3", make(new_bundle), TOKEN)
    assert "the active version keeps serving" in str(exc.value)
    _assert_unchanged(reg, registry_root, before)


def test_tampered_upload_refused(reg, registry_root, new_bundle):
    reg.get("iiwa7")
    (new_bundle / "extra.txt").write_text("hello")
    with pytest.raises(UploadRefused, match="does not verify: no unlisted files"):
        reg.upload("iiwa7", "v3", tar_of(new_bundle), TOKEN)
    assert not (registry_root / "iiwa7" / "v3").exists()
    assert reg.get("iiwa7").version == "v10"


def _sym(name: str, target: str, kind=tarfile.SYMTYPE) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = target
    return info


@pytest.mark.parametrize("member, pattern", [
    (tarfile.TarInfo("../evil.txt"), "unsafe path"),
    (tarfile.TarInfo("v3/../../evil.txt"), "unsafe path"),
    (tarfile.TarInfo("/tmp/evil.txt"), "unsafe path"),
    (tarfile.TarInfo("a\\..\\evil.txt"), "unsafe path"),
    (_sym("link", "/etc/passwd"), "symbolic link"),
    (_sym("hard", "/etc/passwd", tarfile.LNKTYPE), "hard link"),
])
def test_path_traversal_and_links_refused(reg, registry_root, new_bundle, tmp_path, member, pattern):
    members = [(tarfile.TarInfo(p.name), p.read_bytes()) for p in new_bundle.iterdir()]
    data = None if member.issym() or member.islnk() else b"pwned"
    blob = tar_with([(member, data), *members])
    with pytest.raises(UploadRefused, match=pattern):
        reg.upload("iiwa7", "v3", blob, TOKEN)
    assert not (registry_root / "iiwa7" / "v3").exists()
    assert not (registry_root / "evil.txt").exists() and not (registry_root / "iiwa7" / "evil.txt").exists()
    assert not Path("/tmp/evil.txt").exists()


def test_upload_size_limits(registry_root, new_bundle):
    reg = Registry(registry_root, token=TOKEN, max_upload_bytes=2000)
    with pytest.raises(UploadRefused, match="byte limit") as exc:
        reg.upload("iiwa7", "v3", tar_of(new_bundle, mode="w"), TOKEN)
    assert exc.value.http_status == 413
    # A small compressed archive that unpacks beyond the limit (a zip bomb) is stopped while unpacking.
    bomb = gzip.compress(tar_with([(tarfile.TarInfo("m"), b" " * 3000), (tarfile.TarInfo("n"), b" " * 3000)]))
    assert len(bomb) < 4000
    with pytest.raises(UploadRefused, match="byte limit"):
        Registry(registry_root, token=TOKEN, max_upload_bytes=4000).upload("iiwa7", "v3", bomb, TOKEN)
    reg3 = Registry(registry_root, token=TOKEN, max_members=2)
    with pytest.raises(UploadRefused, match="more than 2 files"):
        reg3.upload("iiwa7", "v3", tar_with([(tarfile.TarInfo(f"f{i}"), b"") for i in range(3)]), TOKEN)
    assert not (registry_root / "iiwa7" / "v3").exists()


def test_reload_picks_up_changes_and_keeps_serving_on_failure(reg, registry_root, new_bundle):
    assert reg.reload().added == ["iiwa7: v10"]
    assert reg.reload().changed == []
    shutil.copytree(new_bundle, registry_root / "iiwa7" / "v3")
    (registry_root / "iiwa7" / "ACTIVE").write_text("v3\n")
    report = reg.reload()
    assert report.changed == ["iiwa7: v10 -> v3"] and report.ok
    assert reg.get("iiwa7").version == "v3"
    # ACTIVE now names a broken version: the reload reports it and v3 keeps serving.
    (registry_root / "iiwa7" / "v2" / "manifest.json").write_text('{"broken": ')
    (registry_root / "iiwa7" / "ACTIVE").write_text("v2\n")
    report = reg.reload()
    assert "iiwa7/v2" in report.failed and not report.changed
    assert reg.get("iiwa7").version == "v3"
    # A served version whose files change on disk into something invalid keeps serving from memory.
    (registry_root / "iiwa7" / "ACTIVE").write_text("v3\n")
    (registry_root / "iiwa7" / "v3" / "junk").write_text("x")
    report = reg.reload()
    assert "iiwa7/v3" in report.failed
    assert reg.get("iiwa7").version == "v3"


def test_hot_reload_under_concurrent_reads(reg, registry_root):
    """Threads hammer get() + estimate while the main thread activates and reloads: no errors, complete answers."""
    robot = get_robot("iiwa7")
    rng = np.random.default_rng(0)
    q = robot.random_configurations(8, rng, margin=0.1)
    tau = rng.normal(0.0, 5.0, size=(8, 7))
    # Each reader its own gravity vector (a tilted base): requests differ as they do in service.
    gravities = [np.array([0.0, 0.0, -9.81]), np.array([0.5, 0.0, -9.79]), np.array([0.0, -0.7, -9.78]),
                 np.array([0.3, 0.3, -9.8])]
    expected = {}
    for v in ("v1", "v2", "v10"):
        b = load_bundle(registry_root / "iiwa7" / v)
        expected[v] = (b.estimator.damping, [b.estimator.estimate(JointInputs.build(robot, q, tau=tau, gravity=g))
                                             .wrench for g in gravities])
    reg.get("iiwa7")
    stop = threading.Event()
    errors: list[BaseException] = []
    seen: dict[str, int] = {}
    count = [0]

    def reader(i: int) -> None:
        inputs = JointInputs.build(robot, q, tau=tau, gravity=gravities[i])
        try:
            while not stop.is_set():
                b = reg.get("iiwa7")
                damping, wrench = expected[b.version]
                assert b.estimator.damping == damping and b.manifest.version == b.version
                out = b.estimate(inputs)  # the estimator itself is not thread-safe; the bundle serialises
                np.testing.assert_allclose(out.wrench, wrench[i], rtol=1e-9, atol=1e-9)
                seen[b.version] = seen.get(b.version, 0) + 1
                count[0] += 1
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=reader, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    # until the readers have estimated 100 times on every version and 10 switches were made; the deadline only
    # bounds a failure (a loaded machine takes longer, the test never assumes how long)
    deadline = time.monotonic() + 120.0
    versions = ["v1", "v2", "v10"]
    i = 0
    while not (count[0] > 100 and len(seen) == 3 and i > 10) and not errors and time.monotonic() < deadline:
        reg.activate("iiwa7", versions[i % 3], TOKEN)
        (registry_root / "iiwa7" / "ACTIVE").write_text(versions[(i + 1) % 3] + "\n")
        reg.reload()
        i += 1
    stop.set()
    for t in threads:
        t.join(10)
    assert not errors, errors[:3]
    assert count[0] > 100 and len(seen) == 3 and i > 10


def test_registry_root_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv("WRENCH_REGISTRY", raising=False)
    assert registry_root(None) == EMBEDDED_ROOT == Path(__file__).resolve().parents[2] / "models"
    monkeypatch.setenv("WRENCH_REGISTRY", str(tmp_path))
    assert registry_root(None) == tmp_path
    assert registry_root(tmp_path / "cli") == tmp_path / "cli"
    monkeypatch.setenv("WRENCH_REGISTRY_TOKEN", "tok")
    reg = Registry.from_env(tmp_path)
    assert reg.writable
    with pytest.raises(RegistryError, match="does not exist"):
        Registry(tmp_path / "missing")
