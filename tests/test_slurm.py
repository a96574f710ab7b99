"""The demo workflow through a real SLURM controller on this machine.

The test starts its own one-node cluster: ``munged`` on a private socket and
key, ``slurmctld`` and ``slurmd`` on free ports with a ``slurm.conf`` in a
temporary directory (one node ``CPUs=2``, one partition), runs a small demo
with ``--profile profiles/slurm`` through ``snakemake-executor-plugin-slurm``
and compares its outputs byte for byte with a local run of the same config.
Every daemon it started is stopped again, also when the test fails.

No cgroups are needed: processes are tracked by ``proctrack/linuxproc`` and
``task/none``. No database either, which decides how the requested resources
are checked. ``sacct`` reads only the accounting storage: with
``accounting_storage/none`` it stops with "Slurm accounting storage is
disabled", and the only other storage of Debian's SLURM 22.05 is
``accounting_storage/slurmdbd``, whose daemon stores into MySQL/MariaDB
only (there is no file backend any more). So the test checks each job's
requested CPUs, memory and time limit in the job-completion file
(``jobcomp/filetxt``, one line per finished job with ``TimeLimit`` and
``Tres=cpu=..,mem=..``) and in ``scontrol show job`` (which names the rule
in the job's comment; ``MinJobAge`` keeps finished jobs there for an hour).
The executor then queries job states with ``squeue`` (its
``--slurm-status-command squeue``), as it does on clusters without
accounting.

The cluster's configuration is in a temporary directory, named by
``SLURM_CONF``. Inside a job, ``snakemake-executor-plugin-slurm-jobstep``
removes every ``SLURM_*`` variable but the allocation's before it starts
the job's ``srun``, ``SLURM_CONF`` too, and ``srun`` would then look for
``/etc/slurm/slurm.conf``. A two-line ``srun`` placed on the run's ``PATH``
sets ``SLURM_CONF`` again and runs the real one.

Debian's ``slurm-wlm`` and ``munge`` are installed with apt-get when missing
and the test runs as root, as ``scripts/system-packages.sh`` installs the
optional packages; otherwise the test is skipped and says why.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from test_workflow import REPO, _snakemake

pytestmark = pytest.mark.slow

#: Debian packages of the cluster: the daemons and client commands, and the authentication daemon
PACKAGES = ("slurm-wlm", "munge")
DAEMONS = {"munged": "/usr/sbin/munged", "slurmctld": "/usr/sbin/slurmctld", "slurmd": "/usr/sbin/slurmd"}
CLIENTS = ("sbatch", "srun", "squeue", "scontrol", "scancel", "sinfo")

#: a small demo (4 frames, 600 source vertices, one target): about a minute on 2 cores when run locally
SMALL_DEMO = {
    "datasets": {"demo": {
        "demo": {"seed": 0, "n_frames": 4, "source_vertices": 600, "target_factor": 2.0, "cameras": 2, "noise": 0.001},
        "reference_frame": "first",
        "target_transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    }},
    "hrbf": {"frames_per_job": 2},
    "track": {"frames_per_job": 2},
}
PARTITION = "transplanttest"


def _have_slurm() -> bool:
    return all(Path(p).exists() for p in DAEMONS.values()) and all(shutil.which(c) for c in CLIENTS)


def _install_slurm() -> None:
    """Install slurm-wlm and munge with apt-get (as root), or skip with the reason."""
    if _have_slurm():
        return
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        pytest.skip(f"SLURM is not installed and the test is not root with apt-get; install it with: sudo apt-get install {' '.join(PACKAGES)}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *PACKAGES]):
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.skip(f"could not install {' '.join(PACKAGES)} ({' '.join(cmd)} exited {proc.returncode}): {proc.stderr.strip()[-500:]}")
    if not _have_slurm():
        pytest.skip(f"{' '.join(PACKAGES)} installed but {', '.join(DAEMONS.values())} or {', '.join(CLIENTS)} are missing")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _memory_mb() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) // 1024
    raise RuntimeError("no MemTotal in /proc/meminfo")


SLURM_CONF = """\
ClusterName=transplanttest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={dir}/munge.sock
StateSaveLocation={dir}/state
SlurmdSpoolDir={dir}/spool
SlurmctldPidFile={dir}/slurmctld.pid
SlurmdPidFile={dir}/slurmd.pid
SlurmctldLogFile={dir}/slurmctld.log
SlurmdLogFile={dir}/slurmd.log
# no cgroups: processes are tracked by their parent ids
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/linux
# no database: the finished jobs' requests go to a job-completion file
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc={dir}/jobcomp.txt
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
# finished jobs stay visible to squeue and scontrol for an hour
MinJobAge=3600
ReturnToService=2
MpiDefault=none
SlurmdParameters=config_overrides
NodeName={host} NodeAddr=127.0.0.1 CPUs=2 RealMemory={memory} State=UNKNOWN
PartitionName={partition} Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""

CGROUP_CONF = """\
# read by slurmd only when a cgroup plugin is configured (slurm.conf uses none)
CgroupPlugin=autodetect
ConstrainCores=no
ConstrainRAMSpace=no
"""


class LocalSlurm:
    """munged, slurmctld and slurmd for one localhost node, in directory ``root``; a context manager."""

    def __init__(self, root: Path):
        self.root = root
        self.conf = root / "slurm.conf"
        self.host = socket.gethostname().split(".")[0]
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ, SLURM_CONF=str(self.conf))

    def __enter__(self) -> "LocalSlurm":
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _spawn(self, name: str, *args: str) -> None:
        log = open(self.root / f"{name}.out", "w")
        self.procs[name] = subprocess.Popen([DAEMONS[name], *args], stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                            stdin=subprocess.DEVNULL)
        log.close()

    def _start(self) -> None:
        d = self.root
        for sub in ("state", "spool"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        key = d / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o600)
        ctld_port, d_port = _free_ports(2)
        memory = max(1000, int(0.8 * _memory_mb()))
        self.conf.write_text(SLURM_CONF.format(host=self.host, ctld_port=ctld_port, d_port=d_port, dir=d, memory=memory,
                                               partition=PARTITION))
        (d / "cgroup.conf").write_text(CGROUP_CONF)
        # --force: run as root and with the key outside /etc/munge
        self._spawn("munged", "-F", "--force", f"--socket={d}/munge.sock", f"--key-file={key}", f"--pid-file={d}/munged.pid",
                    f"--log-file={d}/munged.log", f"--seed-file={d}/munged.seed")
        self._wait(lambda: (d / "munge.sock").exists(), "munged", 20)
        self._spawn("slurmctld", "-D", "-i", "-f", str(self.conf))
        self._wait(lambda: self._run("sinfo", "-h", check=False).returncode == 0, "slurmctld", 30)
        self._spawn("slurmd", "-D", "-f", str(self.conf), "-N", self.host)
        self._wait(lambda: "idle" in self._run("sinfo", "-h", "-o", "%T", check=False).stdout, "slurmd", 60)

    def _run(self, *cmd: str, check: bool = True) -> subprocess.CompletedProcess:
        proc = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=60)
        if check and proc.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr}")
        return proc

    def _wait(self, ready, name: str, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for n, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{n} exited with {p.returncode} while starting {name}:\n{self.logs()}")
            if ready():
                return
            time.sleep(0.5)
        raise RuntimeError(f"{name} was not ready after {seconds} s:\n{self.logs()}")

    def logs(self) -> str:
        out = []
        for f in sorted(self.root.glob("*.log")) + sorted(self.root.glob("*.out")):
            out.append(f"--- {f.name}\n" + "\n".join(f.read_text(errors="replace").splitlines()[-30:]))
        return "\n".join(out)

    def srun_shim(self, bindir: Path) -> Path:
        """``bindir``/srun: the real srun with this cluster's ``SLURM_CONF`` (see the module docstring)."""
        bindir.mkdir(parents=True, exist_ok=True)
        shim = bindir / "srun"
        shim.write_text(f"#!/bin/sh\nSLURM_CONF={shlex.quote(str(self.conf))} exec {shutil.which('srun')} \"$@\"\n")
        shim.chmod(0o755)
        return bindir

    def jobs(self) -> list[dict[str, str]]:
        """Every job the controller knows (``scontrol show job -o``), as key -> value."""
        text = self._run("scontrol", "show", "job", "-o").stdout
        return [dict(re.findall(r"(\w[\w/:]*)=(\S*)", line)) for line in text.splitlines() if line.startswith("JobId=")]

    def stop(self) -> None:
        """Cancel the jobs, then stop slurmd, slurmctld and munged (SIGTERM, SIGKILL after 20 s)."""
        if "slurmctld" in self.procs and self.procs["slurmctld"].poll() is None:
            subprocess.run(["scancel", "--full", "-u", "root"], env=self.env, capture_output=True, timeout=30)
        for name in ("slurmd", "slurmctld", "munged"):
            p = self.procs.get(name)
            if p is None or p.poll() is not None:
                continue
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)


def _plys(work: Path) -> dict[str, bytes]:
    """Every mesh the run wrote below results/ (reconstruction, registration, retargeted and transplanted frames)."""
    return {str(p.relative_to(work)): p.read_bytes() for p in sorted((work / "results").rglob("*.ply"))}


def test_demo_through_slurm_gives_the_local_results(tmp_path):
    _install_slurm()
    local = tmp_path / "local"
    cluster = tmp_path / "slurm run"
    for work in (local, cluster):
        work.mkdir()
        (work / "small demo.yaml").write_text(yaml.safe_dump(SMALL_DEMO))
    _snakemake(local, "--configfile", "small demo.yaml", "--quiet")
    # what each submitted job asks for, as Snakemake computes it
    dry = _snakemake(cluster, "--configfile", "small demo.yaml", "-n", "--profile", str(REPO / "profiles" / "slurm")).stdout
    expected = {}
    for block in dry.split("\nrule ")[1:]:
        rule = block.split(":", 1)[0]
        res = dict(re.findall(r"\b(mem_mb|runtime)=(\d+)", block.split("resources:")[1].splitlines()[0])) if "resources:" in block else {}
        threads = re.search(r"threads: (\d+)", block)
        expected.setdefault(rule, []).append((int(threads.group(1)) if threads else 1, int(res.get("mem_mb", 0)), int(res.get("runtime", 0))))

    with LocalSlurm(tmp_path / "cluster") as slurm:
        t0 = time.monotonic()
        proc = _snakemake(
            cluster, "--configfile", "small demo.yaml", "--profile", str(REPO / "profiles" / "slurm"),
            # the profile's partition and account name a real cluster's: this one's partition, no accounts
            "--default-resources", f"slurm_partition={PARTITION}", "--slurm-no-account",
            "--slurm-status-command", "squeue", "--slurm-init-seconds-before-status-checks", "2",
            "--latency-wait", "5", "--jobs", "4", "--slurm-keep-successful-logs",
            check=False, env_extra={"SLURM_CONF": str(slurm.conf), "PATH": f"{slurm.srun_shim(tmp_path / 'bin')}:{os.environ['PATH']}"},
        )
        wall = time.monotonic() - t0
        assert proc.returncode == 0, f"the SLURM run failed ({proc.returncode}):\n{proc.stderr[-6000:]}\n{slurm.logs()}"
        jobs = slurm.jobs()
    jobcomp = (tmp_path / "cluster" / "jobcomp.txt").read_text().splitlines()
    print(f"SLURM run: {len(jobs)} jobs, {wall:.0f} s wall")

    # the same files, byte for byte
    a, b = _plys(local), _plys(cluster)
    assert a.keys() == b.keys() and len(a) > 10
    assert [k for k in a if a[k] != b[k]] == []

    # every non-local job went through the controller, completed, with the resources Snakemake declared
    submitted = {rule: runs for rule, runs in expected.items() if rule in ("hrbf", "hrbf_target", "template", "track", "register",
                                                                        "retarget", "transfer_setup", "transplant", "export")}
    assert sum(map(len, submitted.values())) == len(jobs) == len(jobcomp) == 12
    seen = {}
    for job in jobs:
        assert job["JobState"] == "COMPLETED" and job["Partition"] == PARTITION, job
        rule = re.match(r"rule_(\w+?)_wildcards", job["Comment"]).group(1)
        cpus = int(job["NumCPUs"])
        mem = int(re.search(r"mem=(\d+)M", job["TRES"]).group(1))
        h, m, s = (int(x) for x in job["TimeLimit"].split(":")[-3:])
        seen.setdefault(rule, []).append((cpus, mem, 60 * h + m + s // 60))
        # the job-completion file has the same request
        line = next(ln for ln in jobcomp if f"JobId={job['JobId']} " in ln)
        assert f"Tres=cpu={cpus},mem={mem}M" in line and "JobState=COMPLETED" in line
    assert {r: sorted(v) for r, v in seen.items()} == {r: sorted(v) for r, v in submitted.items()}
