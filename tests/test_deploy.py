"""Every file in deploy/ is exercised: configs parsed and checked, certificates made, units verified,
the commands of the units, the container file and the README parsed by the CLI, a plain cell run on
loopback, and the router command's errors."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from test_security import DEPLOY, PREFIX, SCENE, Instance, free_port, get_ok, settle

from client import keys
from graspsearch import cli
from graspsearch.bench.cell import spawn_router
from service.commands import router

ZENOH = DEPLOY / "zenoh"
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))
ROLES = ("service", "sensor", "controller")
CONFIGS = sorted(ZENOH.glob("*.json5"))
ETC_ZENOH = "/etc/graspsearch/zenoh/"
ETC_CERTS = "/etc/graspsearch/certs/"
BINARY = "/opt/graspsearch/venv/bin/graspsearch"
COMMON_NAMES = {f"graspsearch-{r}" for r in ROLES}


def cfg(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


def test_every_file_in_deploy_is_covered_here():
    covered = {p.relative_to(DEPLOY) for p in CONFIGS + UNITS}
    covered |= {Path("make-dev-certs"), Path("Containerfile"), Path("README.md")}
    present = {p.relative_to(DEPLOY) for p in DEPLOY.rglob("*") if p.is_file()}
    assert present == covered
    assert {p.name for p in CONFIGS} == {f"{r}{v}.json5" for r in ("router", *ROLES) for v in ("", "-secure")}
    assert {p.name for p in UNITS} == {"graspsearch-router.service", "graspsearch-service@.service",
                                       "graspsearch-sensors@.service", "graspsearch-controller@.service"}


def test_no_private_key_is_tracked():
    tracked = subprocess.run(["git", "ls-files", str(DEPLOY)], capture_output=True, text=True,
                             cwd=DEPLOY.parent, check=True).stdout.split()
    assert tracked, "deploy/ is not tracked by git"
    assert not [t for t in tracked if t.endswith((".key", ".pem", ".crt", ".srl"))]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_parses_and_is_closed(path):
    """Explicit endpoints, no scouting, no admin space; secure ones TLS-only with the role's certificate."""
    config = zenoh.Config.from_file(str(path))
    role = path.name.removesuffix(".json5").removesuffix("-secure")
    secure = path.name.endswith("-secure.json5")
    assert cfg(config, "mode") == ("router" if role == "router" else "client")
    assert cfg(config, "scouting/multicast/enabled") is False
    assert cfg(config, "scouting/gossip/enabled") is False
    assert cfg(config, "adminspace/enabled") is False
    listen, connect = cfg(config, "listen/endpoints"), cfg(config, "connect/endpoints")
    proto = "tls" if secure else "tcp"
    if role == "router":
        assert listen == [f"{proto}/0.0.0.0:7447"] and connect == []
    else:
        assert listen == [] and connect == [f"{proto}/graspsearch-router:7447"]
    tls = cfg(config, "transport/link/tls")
    if not secure:
        assert cfg(config, "access_control/enabled") is False
        assert all(v is None for v in tls.values())
        return
    assert cfg(config, "transport/link/protocols") == ["tls"]
    assert tls["enable_mtls"] is True and tls["close_link_on_expiration"] is True
    own = f"{ETC_CERTS}{role}/"  # the role's own directory: every path of the config is in it
    assert tls["root_ca_certificate"] == own + "ca.crt"
    side = "listen" if role == "router" else "connect"
    other = "connect" if role == "router" else "listen"
    assert (tls[f"{side}_certificate"], tls[f"{side}_private_key"]) == (own + f"{role}.crt",
                                                                          own + f"{role}.key")
    assert set(re.findall(r"/etc/graspsearch/certs/[^\"]*", path.read_text())) == {
        own + "ca.crt", own + f"{role}.crt", own + f"{role}.key"}
    assert tls[f"{other}_certificate"] is None and tls[f"{other}_private_key"] is None
    assert cfg(config, "access_control/enabled") is (role == "router")


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_config_bounds_reassembly_at_the_protocols_message_limit(path):
    """zenoh reassembles at most the protocol's message limit plus 64 KiB of framing per message (its
    default 1 GiB let four 200 MB puts take a service to 662 MB); the service sets the same itself."""
    from client.protocol import MAX_MESSAGE_BYTES
    from service.config import ServiceConfig
    from service.server import session_config

    key = "transport/link/rx/max_message_size"
    limit = MAX_MESSAGE_BYTES + 64 * 1024
    assert cfg(zenoh.Config.from_file(str(path)), key) == limit
    assert cfg(session_config(ServiceConfig()), key) == limit
    # without a file, a service that accepts larger views reassembles them too
    larger = ServiceConfig(max_message_bytes=MAX_MESSAGE_BYTES * 2)
    assert cfg(session_config(larger), key) == MAX_MESSAGE_BYTES * 2 + 64 * 1024
    if path.name.startswith("service"):
        from_file = ServiceConfig(zenoh_config=str(path), listen=(), max_message_bytes=MAX_MESSAGE_BYTES * 2)
        assert cfg(session_config(from_file), key) == limit  # the file's smaller limit is kept


def test_router_command_without_a_file_bounds_reassembly_too():
    """`graspsearch router --listen E` (the routers of the tests and benchmarks) has the configs' limit."""
    from client.protocol import MAX_MESSAGE_BYTES
    from service.commands.router import build_config

    key = "transport/link/rx/max_message_size"
    assert cfg(build_config(None, ["tcp/127.0.0.1:7447"], []), key) == MAX_MESSAGE_BYTES + 64 * 1024


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_the_config_parser_is_strict_so_parsing_checks_every_key(path, tmp_path):
    """zenoh's parser (the same code as zenohd's) refuses unknown keys: a misspelt one is caught."""
    text = path.read_text()
    assert text.count("  mode:") == 1
    bad = tmp_path / path.name
    bad.write_text(text.replace("  mode:", "  mood:"))
    with pytest.raises(zenoh.ZError, match="mood"):
        zenoh.Config.from_file(str(bad))


def test_router_acl_is_default_deny_and_grants_each_role_exactly_its_keys():
    acl = cfg(zenoh.Config.from_file(str(ZENOH / "router-secure.json5")), "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert {cn for s in subjects.values() for cn in s["cert_common_names"]} == COMMON_NAMES
    for s in subjects.values():  # matched by common name alone (no interface, user or link escape)
        assert all(v is None for k, v in s.items() if k not in ("id", "cert_common_names")), s
    views, alive, errors = keys.views_all(PREFIX), keys.alive_all(PREFIX), keys.errors_all(PREFIX)
    answers = {f"{PREFIX}/svc/*/plan/*", f"{PREFIX}/svc/*/status/*"}
    deletes = [f"{PREFIX}/svc/*/delete/**"]
    assert keys.delete_all(PREFIX, "x").replace("/x/", "/*/") == deletes[0]

    def grants(role: str) -> set[tuple[str, str, str]]:
        (policy,) = [p for p in acl["policies"] if p["id"] == role]
        assert [cn for s in policy["subjects"] for cn in subjects[s]["cert_common_names"]] == [
            f"graspsearch-{role}"]
        return {(flow, msg, k) for rid in policy["rules"] for flow in rules[rid]["flows"]
                for msg in rules[rid]["messages"] for k in rules[rid]["key_exprs"]}

    def each(flow, msgs, exprs):
        return {(flow, m, k) for m in msgs for k in exprs}

    assert grants("sensor") == (
        each("ingress", ["put"], [views]) | each("egress", ["declare_subscriber"], [views])
        | each("ingress", ["declare_subscriber"], [errors]) | each("egress", ["put"], [errors]))
    assert grants("controller") == (
        each("ingress", ["query"], answers) | each("egress", ["reply", "declare_queryable"], answers)
        | each("ingress", ["query"], deletes) | each("egress", ["reply", "declare_queryable"], deletes)
        | each("ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive])
        | each("egress", ["liveliness_token", "reply"], [alive]))
    assert grants("service") == (
        each("ingress", ["declare_subscriber"], [views]) | each("egress", ["put"], [views])
        | each("ingress", ["declare_queryable", "reply"], answers) | each("egress", ["query"], answers)
        | each("ingress", ["declare_queryable", "reply"], deletes) | each("egress", ["query"], deletes)
        | each("ingress", ["liveliness_token"], [alive])
        | each("ingress", ["put"], [errors]) | each("egress", ["declare_subscriber"], [errors]))


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True).stdout


def test_make_dev_certs_gives_each_role_its_own_directory_and_keeps_the_ca_key_apart(tmp_path):
    assert shutil.which("openssl"), "openssl is not installed: the Makefile's setup must install it"
    out = tmp_path / "certs"
    subprocess.run([str(DEPLOY / "make-dev-certs"), str(out), "--router-name", "cell-7.example",
                    "--router-name", "10.1.2.3", "--test-extras"],
                   check=True, capture_output=True, timeout=60)
    roles = ["router", *ROLES, "intruder", "other-controller"]
    files = {str(p.relative_to(out)) for p in out.rglob("*")}
    cas = {f"{c}{f}" for c in ("ca", "other-ca") for f in ("", f"/{c}.crt", f"/{c}.key")}
    assert files == cas | {f"{r}{f}" for r in roles for f in ("", "/ca.crt", f"/{r}.crt", f"/{r}.key")}
    for d in [out, *(p for p in out.iterdir())]:
        assert d.is_dir() and stat.S_IMODE(d.stat().st_mode) == 0o700, d.name
    for key in out.rglob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key.name
    ca_key = (out / "ca" / "ca.key").read_bytes()
    for role in roles:  # a role's directory has no CA key, and no other role's key
        assert not any(p.read_bytes() == ca_key for p in (out / role).iterdir())
        assert {p.name for p in (out / role).glob("*.key")} == {f"{role}.key"}
        assert (out / role / "ca.crt").read_bytes() == (out / "ca" / "ca.crt").read_bytes()
    for role in roles:
        crt = str(out / role / f"{role}.crt")
        cn = role.removeprefix("other-")
        assert f"CN=graspsearch-{cn}" in openssl("x509", "-in", crt, "-noout", "-subject").replace(" ", "")
        issuer, stranger = out / "ca" / "ca.crt", out / "other-ca" / "other-ca.crt"
        if role.startswith("other-"):
            issuer, stranger = stranger, issuer
        openssl("verify", "-CAfile", str(issuer), crt)
        refused = subprocess.run(["openssl", "verify", "-CAfile", str(stranger), crt], capture_output=True)
        assert refused.returncode != 0, role
        pub_crt = openssl("x509", "-in", crt, "-noout", "-pubkey")
        assert pub_crt == openssl("pkey", "-in", str(out / role / f"{role}.key"), "-pubout"), role
    san = openssl("x509", "-in", str(out / "router" / "router.crt"), "-noout", "-ext", "subjectAltName")
    for name in ("DNS:localhost", "IP Address:127.0.0.1", "DNS:graspsearch-router", "DNS:cell-7.example",
                 "IP Address:10.1.2.3"):
        assert name in san
    again = subprocess.run([str(DEPLOY / "make-dev-certs"), str(out)], capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr  # never overwrites a CA
    assert (out / "ca" / "ca.key").read_bytes() == ca_key


@pytest.mark.parametrize(("argv", "message"), [([], "usage"), (["--days", "x", "d"], "--days"),
                                               (["--bogus", "d"], "unknown option --bogus")])
def test_make_dev_certs_refuses_bad_arguments(tmp_path, argv, message):
    proc = subprocess.run([str(DEPLOY / "make-dev-certs"), *argv], capture_output=True, text=True,
                          cwd=tmp_path, timeout=30)
    assert proc.returncode == 2 and message in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_plain_cell_runs_on_loopback():
    """The plain router config routes views to the service, queries to it, liveliness to the controller."""
    port = free_port()
    proc, endpoints = spawn_router(["--config", str(ZENOH / "router.json5"),
                                    "--cfg", f'listen/endpoints:["tcp/127.0.0.1:{port}"]'])
    sessions = []
    try:
        assert endpoints == [f"tcp/127.0.0.1:{port}"]

        def open_(role: str) -> zenoh.Session:
            config = zenoh.Config.from_file(str(ZENOH / f"{role}.json5"))
            config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            sessions.append(zenoh.open(config))
            return sessions[-1]

        inst = Instance(open_("service"))
        sensor, controller = open_("sensor"), open_("controller")
        seen: set[str] = set()
        lock = threading.Lock()

        def on_token(sample):
            with lock:
                seen.add(str(sample.key_expr))

        watch = controller.liveliness().declare_subscriber(keys.alive_all(PREFIX), on_token, history=True)
        assert settle(lambda: seen == {keys.alive_key(PREFIX, "inst-1")})
        view = os.urandom(3 << 20)
        sensor.put(keys.view_key(PREFIX, SCENE, "cam_a"), view,
                   congestion_control=zenoh.CongestionControl.BLOCK)
        assert inst.got_view.wait(5.0)
        assert inst.views == [(keys.view_key(PREFIX, SCENE, "cam_a"), view)]
        assert get_ok(controller, keys.plan_key(PREFIX, "inst-1", SCENE)) == [b"plan"]
        del watch
    finally:
        for s in sessions:
            s.close()
        proc.terminate()
        assert proc.wait(timeout=10) == 0


# ------------------------------------------------------------------ commands of units, image and README
def parse_cli(argv: list[str]) -> object:
    """The ``graspsearch`` CLI's parse of ``argv`` (``SystemExit`` on a bad command line)."""
    return cli.build_parser(argv).parse_args(argv)


def check_command(argv: list[str]) -> None:
    """``argv`` parses, and every config file it names is a shipped one."""
    args = parse_cli(argv)
    for value in vars(args).values():
        if isinstance(value, str) and value.startswith(ETC_ZENOH):
            assert (ZENOH / value.removeprefix(ETC_ZENOH)).is_file(), value
        if isinstance(value, str) and value.startswith("deploy/"):
            assert (DEPLOY.parent / value).is_file(), value


def unit_exec_start(path: Path) -> list[str]:
    text = path.read_text().replace("\\\n", " ")
    (line,) = [x for x in text.splitlines() if x.startswith("ExecStart=")]
    return shlex.split(line.removeprefix("ExecStart=").replace("%i", "x").replace("%H", "host"))


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_command_parses_and_uses_its_roles_secure_config(unit):
    argv = unit_exec_start(unit)
    assert argv[0] == BINARY
    check_command(argv[1:])
    role = {"router": "router", "service@": "service", "sensors@": "sensor",
            "controller@": "controller"}[unit.name.removeprefix("graspsearch-").removesuffix(".service")]
    configs = [a for a in argv if a.startswith(ETC_ZENOH)]
    assert configs == [f"{ETC_ZENOH}{role}-secure.json5"]


KEY_DIRS = ("ca", "router", *ROLES)


def unit_settings(path: Path) -> dict[str, list[str]]:
    """``key -> values`` of a unit file's [Service] section (continuation lines joined)."""
    text = path.read_text().replace("\\\n", " ")
    section, out = "", {}
    for line in text.splitlines():
        if line.startswith("["):
            section = line.strip("[]")
        elif section == "Service" and "=" in line and not line.startswith("#"):
            key, value = line.split("=", 1)
            out.setdefault(key, []).append(value)
    return out


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_each_unit_runs_as_its_roles_user_and_cannot_reach_the_ca_or_another_roles_key(unit):
    role = {"router": "router", "service@": "service", "sensors@": "sensor",
            "controller@": "controller"}[unit.name.removeprefix("graspsearch-").removesuffix(".service")]
    conf = unit_settings(unit)
    assert conf["User"] == [f"graspsearch-{role}"] and conf["Group"] == [f"graspsearch-{role}"]
    (hidden,) = conf["InaccessiblePaths"]
    assert sorted(hidden.split()) == sorted(f"-{ETC_CERTS}{d}" for d in KEY_DIRS if d != role)
    for key in ("ReadWritePaths", "BindPaths", "BindReadOnlyPaths", "LoadCredential"):
        assert key not in conf, key  # nothing brings a key directory back in
    assert conf["ProtectSystem"] == ["strict"]
    mentioned = set(re.findall(r"/etc/graspsearch/certs/[\w.-]*", unit.read_text()))
    assert mentioned == {f"{ETC_CERTS}{d}" for d in KEY_DIRS if d != role}  # only to hide them
    (config,) = [a for a in unit_exec_start(unit) if a.startswith(ETC_ZENOH)]
    config_text = (ZENOH / config.removeprefix(ETC_ZENOH)).read_text()
    keys_read = re.findall(r"/etc/graspsearch/certs/[^\"]*", config_text)
    assert keys_read and all(k.startswith(f"{ETC_CERTS}{role}/") for k in keys_read)


def test_units_pass_systemd_analyze_verify(tmp_path):
    """systemd's own check (unknown keys, bad values, missing binaries), with the binary of this venv."""
    analyze = shutil.which("systemd-analyze")
    binary = shutil.which("graspsearch") or str(Path(cli.__file__).parents[1] / ".venv/bin/graspsearch")
    assert Path(binary).is_file()
    for unit in UNITS:
        (tmp_path / unit.name.replace("@.", "@x.")).write_text(unit.read_text().replace(BINARY, binary))
    if analyze is None:  # no systemd on this machine: at least the ini structure
        for unit in tmp_path.iterdir():
            sections = re.findall(r"^\[(\w+)\]$", unit.read_text(), re.M)
            assert sections[:2] == ["Unit", "Service"], unit.name
        return
    proc = subprocess.run([analyze, "verify", "--man=no", *sorted(map(str, tmp_path.iterdir()))],
                          capture_output=True, text=True, timeout=120)
    assert (proc.returncode, proc.stderr.strip()) == (0, "")


def test_containerfile_copies_what_exists_and_runs_the_secure_router():
    text = (DEPLOY / "Containerfile").read_text()
    copies = re.findall(r"^COPY (.+) \S+$", text, re.M)
    assert copies
    for sources in copies:
        for src in sources.split():
            assert (DEPLOY.parent / src).exists(), src
    (entry,) = re.findall(r"^ENTRYPOINT (.+)$", text, re.M)
    (cmd,) = re.findall(r"^CMD (.+)$", text, re.M)
    assert json.loads(entry) == ["graspsearch"]
    check_command(json.loads(cmd))
    assert json.loads(cmd)[:3] == ["router", "--config", f"{ETC_ZENOH}router-secure.json5"]
    assert "cp -r deploy/zenoh /etc/graspsearch/zenoh" in text
    assert "certs" not in " ".join(copies)  # certificates are mounted, never baked in
    (volumes,) = re.findall(r"^VOLUME (.+)$", text, re.M)
    assert json.loads(volumes) == ["/var/lib/graspsearch"]  # no volume over the certificates' directory
    pyproject = (DEPLOY.parent / "pyproject.toml").read_text()
    for name in re.findall(r'^license-files = \[(.*)\]$', pyproject, re.M)[0].replace('"', "").split(","):
        assert name.strip() in " ".join(copies).split(), name  # pip install . needs it


def podman_runs() -> list[list[str]]:
    """The words of every ``podman run`` command line in deploy/README.md."""
    text = (DEPLOY / "README.md").read_text()
    runs = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words[:2] == ["podman", "run"]:
                runs.append(words)
    return runs


def test_each_readme_container_mounts_only_its_roles_key_directory():
    runs = podman_runs()
    assert len(runs) == 3
    seen = set()
    for words in runs:
        rest = words[words.index("graspsearch") + 1 :]
        role = {"": "router", "serve": "service", "plan": "controller", "sensors": "sensor"}[
            rest[0] if rest else ""]
        seen.add(role)
        mounts = [words[i + 1] for i, w in enumerate(words) if w == "-v"]
        certs = [m for m in mounts if "certs" in m]
        (mount,) = certs
        src, dst, opts = mount.split(":")
        assert (Path(src).name, dst, opts) == (role, f"{ETC_CERTS}{role}", "ro")
    assert seen == {"router", "service", "controller"}


def readme_commands() -> list[list[str]]:
    """The ``graspsearch`` command lines in deploy/README.md's code blocks (also inside podman run)."""
    text = (DEPLOY / "README.md").read_text()
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                if "graspsearch" not in words:
                    continue
                if words[0] == "graspsearch":
                    commands.append(words[1:])
                elif words[:2] == ["podman", "run"]:
                    rest = words[words.index("graspsearch") + 1 :]
                    commands.append(rest or json.loads(re.findall(r"^CMD (.+)$", (
                        DEPLOY / "Containerfile").read_text(), re.M)[0]))
    return commands


def test_readme_commands_parse_and_name_shipped_files():
    commands = readme_commands()
    assert {c[0] for c in commands} >= {"router", "serve", "sensors", "plan"}
    for argv in commands:
        check_command(argv)
    text = (DEPLOY / "README.md").read_text()
    for path in set(re.findall(r"\bdeploy/[\w./@*{}-]+", text)):
        path = path.rstrip(".")
        if "*" in path or "{" in path:
            assert list(DEPLOY.parent.glob(re.sub(r"\{[^}]*\}", "*", path))), path
        else:
            assert (DEPLOY.parent / path).exists(), path


# ------------------------------------------------------------------------------ the router command
@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [
        ([], router.EXIT_CONFIG, "give --config FILE or at least one --listen"),
        (["--listen", "7447"], router.EXIT_CONFIG, "--listen '7447'"),
        (["--listen", "tcp/127.0.0.1:0", "--cfg", "mode"], router.EXIT_CONFIG, "--cfg 'mode'"),
        (["--listen", "tcp/127.0.0.1:0", "--cfg", "scouting/multicast/enabled:[[["], router.EXIT_CONFIG,
         "--cfg scouting/multicast/enabled"),
        (["--config", "/nonexistent.json5"], router.EXIT_CONFIG, "--config /nonexistent.json5"),
        (["--config", str(ZENOH / "router-secure.json5"), "--cfg", 'listen/endpoints:["tls/127.0.0.1:0"]',
          "--cfg", 'transport/link/tls/listen_certificate:"/nonexistent/router.crt"'], router.EXIT_OPEN,
         "cannot open the zenoh session"),
    ],
)
def test_router_command_names_what_is_wrong(argv, code, message):
    proc = subprocess.run([sys.executable, "-m", "graspsearch.cli",
                           "router", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == code, proc.stderr
    assert message in proc.stderr
    assert "ready" not in proc.stdout


def test_router_listens_only_where_told():
    port = free_port()
    proc, endpoints = spawn_router(["--listen", f"tcp/127.0.0.1:{port}"])
    try:
        assert endpoints == [f"tcp/127.0.0.1:{port}"]
        ss = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout
        mine = [line.split()[3] for line in ss.splitlines() if f"pid={proc.pid}," in line]
        assert mine == [f"127.0.0.1:{port}"]
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
