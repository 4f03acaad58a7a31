"""A real single-node Slurm cluster on localhost for the tests (Debian slurm-wlm + munge).

Everything lives in one temporary directory: a fresh munge key and socket, slurm.conf naming
this host, state and spool directories, logs. munged, slurmctld and slurmd run in the
foreground as children of the test (as root: slurmd must be able to start jobs as any user),
on ports picked free, and are stopped by their pids. Clients find the cluster through
SLURM_CONF, which start() sets in os.environ (so a server started afterwards inherits it).
"""
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import unittest

DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo")


def _which(name):
    return shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin:/usr/bin")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SlurmCluster:
    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="citymesh-slurm-")
        self.procs = {}
        self.node = socket.gethostname().split(".")[0]
        self.conf = os.path.join(self.dir, "slurm.conf")
        self.jobcomp = os.path.join(self.dir, "jobcomp.txt")
        self._old_conf = os.environ.get("SLURM_CONF")

    def path(self, name):
        return os.path.join(self.dir, name)

    def tool(self, name):
        return _which(name)

    def run(self, *args, check=True, timeout=30):
        proc = subprocess.run([_which(args[0]), *args[1:]], capture_output=True, text=True,
                              timeout=timeout, env=dict(os.environ, SLURM_CONF=self.conf))
        if check and proc.returncode != 0:
            raise AssertionError(f"{' '.join(args)} exited {proc.returncode}: {proc.stderr}")
        return proc.stdout

    def start(self, cpus=2, timeout=60):
        missing = [d for d in DAEMONS if not _which(d)]
        if missing:
            # deploy/install-deps.sh installs them; `make test` runs it first.
            raise AssertionError(f"Slurm/munge programs missing: {', '.join(missing)} "
                                 "(run deploy/install-deps.sh: slurm-wlm munge)")
        if os.geteuid() != 0:
            raise unittest.SkipTest("the Slurm test starts slurmd, which must run as root; "
                                    "run ctest as root")
        key = self.path("munge.key")
        subprocess.run([_which("mungekey"), "--create", f"--keyfile={key}"], check=True,
                       capture_output=True)
        os.chmod(key, 0o600)
        self._spawn("munged", [_which("munged"), "--foreground", f"--key-file={key}",
                               f"--socket={self.path('munge.sock')}",
                               f"--pid-file={self.path('munged.pid')}",
                               f"--log-file={self.path('munged.log')}",
                               f"--seed-file={self.path('munge.seed')}", "--force"])
        deadline = time.time() + 10
        while not os.path.exists(self.path("munge.sock")):
            if time.time() > deadline or self.procs["munged"].poll() is not None:
                raise AssertionError(f"munged did not start: {self._tail('munged.log')}")
            time.sleep(0.05)
        for d in ("state", "spool"):
            os.makedirs(self.path(d), exist_ok=True)
        with open(self.conf, "w") as f:
            f.write(f"""ClusterName=citymeshtest
SlurmctldHost={self.node}(127.0.0.1)
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={self.path('munge.sock')}
StateSaveLocation={self.path('state')}
SlurmdSpoolDir={self.path('spool')}
SlurmctldPidFile={self.path('slurmctld.pid')}
SlurmdPidFile={self.path('slurmd.pid')}
SlurmctldLogFile={self.path('slurmctld.log')}
SlurmdLogFile={self.path('slurmd.log')}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc={self.jobcomp}
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
KillWait=15
MinJobAge=300
NodeName={self.node} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=1000 State=UNKNOWN
PartitionName=debug Nodes={self.node} Default=YES MaxTime=INFINITE State=UP
""")
        os.environ["SLURM_CONF"] = self.conf
        self._spawn("slurmctld", [_which("slurmctld"), "-D", "-i", "-f", self.conf])
        deadline = time.time() + timeout
        while True:
            if self.procs["slurmctld"].poll() is not None:
                raise AssertionError(f"slurmctld exited: {self._tail('slurmctld.log')}")
            if subprocess.run([_which("sinfo"), "-h"], capture_output=True).returncode == 0:
                break
            if time.time() > deadline:
                raise AssertionError(f"slurmctld did not answer: {self._tail('slurmctld.log')}")
            time.sleep(0.2)
        self._spawn("slurmd", [_which("slurmd"), "-D", "-N", self.node, "-f", self.conf])
        while True:
            if self.procs["slurmd"].poll() is not None:
                # The one case this test skips: a kernel or container that does not let slurmd
                # run (its log says why).
                raise unittest.SkipTest("slurmd cannot start in this environment: "
                                        + self._tail("slurmd.log"))
            state = self.run("sinfo", "-h", "-n", self.node, "-o", "%T", check=False).strip()
            if state in ("idle", "mixed", "allocated"):
                return self
            if time.time() > deadline:
                raise AssertionError(f"node {self.node} is '{state}', not idle, after {timeout} s;"
                                     f" slurmd.log: {self._tail('slurmd.log')}; slurmctld.log: "
                                     f"{self._tail('slurmctld.log')}")
            time.sleep(0.2)

    def _spawn(self, name, argv):
        with open(self.path(f"{name}.stdout"), "ab") as log:
            self.procs[name] = subprocess.Popen(argv, stdout=log, stderr=log, cwd=self.dir,
                                                start_new_session=True)

    def _tail(self, name, n=2000):
        text = ""
        for f in (name, name.replace(".log", ".stdout")):
            try:
                with open(self.path(f), "rb") as fh:
                    text += fh.read()[-n:].decode("utf-8", "replace")
            except OSError:
                pass
        return text.strip() or "(no log)"

    def jobs(self, name=None):
        """Our cluster's active jobs, one line per array element: [(id, state, name)]."""
        args = ["squeue", "-h", "-r", "-o", "%i %T %j"]
        if name:
            args.append(f"--name={name}")
        return [tuple(l.split()) for l in self.run(*args).splitlines() if l.strip()]

    def completed(self):
        """Jobs that ended (jobcomp/filetxt): [dict of KEY=VALUE]."""
        try:
            with open(self.jobcomp) as f:
                lines = f.read().splitlines()
        except OSError:
            return []
        return [dict(kv.split("=", 1) for kv in l.split() if "=" in kv) for l in lines]

    def stop(self):
        if "slurmctld" in self.procs and self.procs["slurmctld"].poll() is None:
            # Workers first (SIGTERM: they hand back their tasks), then the daemons.
            self.run("scancel", "--user=root", check=False)
            deadline = time.time() + 30
            while time.time() < deadline and self.run("squeue", "-h", check=False).strip():
                time.sleep(0.5)
        for name in ("slurmd", "slurmctld", "munged"):
            p = self.procs.get(name)
            if p and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if self._old_conf is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = self._old_conf

    def cleanup(self):
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)
