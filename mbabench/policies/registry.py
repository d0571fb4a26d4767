"""The policy registry: the built-in policies, policies from installed packages, and their +MBA variants.

A policy is registered as a `PolicySpec`: a name, a builder `(action_dim, agent_pos_dim, profile,
**inputs) -> policy` (the contract of `mbabench.policies.policy`), optionally its own config dataclass
(the profile section `--set <name>.field=value` reaches) with a default per profile, and whether it
can host MBA (`mba.MBAHost`). Installed packages register theirs under the entry-point group
`mbabench.policies` (each entry point names a `PolicySpec`); `load_reference("pkg.module:NAME")`
registers one without installing anything (and the environment variable MBABENCH_POLICIES, a
comma-separated list of such references, does so in every process a sweep starts). Every host gets
`<name>_mba` (MBA around it, `mba.fusion` picking the fusion) without writing a line.

Refused, each in one line naming the package: a plug-in that fails to import, that is not a
`PolicySpec`, whose name is taken (a built-in, another plug-in, or a `_mba` name, kept for the
variants), or whose policy breaks the contract on a tiny batch (`check_contract`, run once per name
and process the first time it is built).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import keyword
import os
from typing import Any, Callable

from mbabench.constants import MBA_SUFFIX
from mbabench.errors import MbabenchError

ENTRY_POINT_GROUP = "mbabench.policies"
REFERENCES_ENV = "MBABENCH_POLICIES"
BUILTIN_PACKAGE = "mbabench"
# The profile's own sections (mbabench.profiles.Profile's fields): no plug-in may be named like one.
RESERVED_SECTIONS = ("name", "training", "eval", "dp3", "dp", "mba")


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What a package registers: see the module docstring and docs/plugins.md."""

    name: str
    build: Callable[..., Any]
    """(action_dim, agent_pos_dim, profile, *, imagined_points, point_cloud_norm) -> policy"""
    config: type | None = None
    """a frozen dataclass: the profile's `<name>` section (None: the policy has no settings of its own)"""
    profile_defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    """profile name -> the section's value in that profile (a profile not listed gets `config()`)"""
    mba_host: bool = False
    """the policy implements `mba.MBAHost`, so `<name>_mba` is registered too"""
    description: str = ""
    package: str = ""
    """filled in by the registry: the distribution (or module) the policy came from"""
    version: str = ""
    reference: str = ""
    """`module:attribute` it was loaded from ('' for built-ins)"""
    object_motion: bool = False
    """trained on the demos' object motion (the +MBA variants)"""
    host: str = ""
    """for a +MBA variant: the policy it wraps"""

    @property
    def builtin(self) -> bool:
        return self.package == BUILTIN_PACKAGE

    def origin(self) -> dict[str, str]:
        """What config.json records about where the policy came from."""
        return {"package": self.package, "version": self.version, "reference": self.reference}


def _builtins() -> dict[str, PolicySpec]:
    from mbabench.policies.dp import build_dp
    from mbabench.policies.dp3 import build_dp3

    version = _distribution_version(BUILTIN_PACKAGE)
    base = dict(package=BUILTIN_PACKAGE, version=version, mba_host=True)
    return {"dp": PolicySpec("dp", lambda a, s, p, **kw: build_dp(a, s, p.dp, **kw), description="image Diffusion Policy", **base),
            "dp3": PolicySpec("dp3", lambda a, s, p, **kw: build_dp3(a, s, p.dp3, **kw),
                              description="3D Diffusion Policy (point clouds)", **base)}


def _distribution_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def mba_variant(host: PolicySpec) -> PolicySpec:
    """`<host>_mba`: MBA around the host's policy, with the profile's `mba` section."""
    from mbabench.policies.mba import MotionBeforeAction

    def build(a, s, p, **kw):
        return MotionBeforeAction(host.build(a, s, p, **kw), p.mba)

    label = "MBA around " + (host.description or host.name)
    return dataclasses.replace(host, name=host.name + MBA_SUFFIX, build=build, config=None, profile_defaults={},
                               mba_host=False, description=label, object_motion=True, host=host.name)


class Registry:
    """Name -> PolicySpec; built-ins first, then plug-ins in load order, each base followed by its variant."""

    def __init__(self):
        self.specs: dict[str, PolicySpec] = {}
        self.checked: set[tuple] = set()  # (policy, widths, points, task inputs, profile) a contract check passed
        for spec in _builtins().values():
            self._add(spec)
        self.builtin_names = tuple(self.specs)
        self.loaded_entry_points = False
        self.failures: dict[str, str] = {}  # entry-point name -> why it was refused

    def _add(self, spec: PolicySpec) -> None:
        self.specs[spec.name] = spec
        if spec.mba_host:
            variant = mba_variant(spec)
            self.specs[variant.name] = variant

    def register(self, spec: Any, package: str, version: str, reference: str) -> PolicySpec:
        """Check `spec` (from `package`) and add it with its variant; refuse it in one line otherwise."""
        if not isinstance(spec, PolicySpec):
            raise MbabenchError(f"policy plug-in {reference!r} from package {package}: is a {type(spec).__name__}, "
                                "not a mbabench.policies.PolicySpec")
        name = spec.name
        if not (isinstance(name, str) and name.isidentifier() and name.islower() and not keyword.iskeyword(name)):
            raise MbabenchError(f"policy plug-in {reference!r} from package {package}: name {name!r} must be a "
                                "lower-case Python identifier (it names run folders and a profile section)")
        if name.endswith(MBA_SUFFIX):
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: names ending in {MBA_SUFFIX} are the "
                                "automatic +MBA variants; register the host and set mba_host=True")
        taken = self.specs.get(name) or self.specs.get(name + MBA_SUFFIX)
        if taken is not None and taken.reference != reference:
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: the name is taken by "
                                f"{'the built-in policy' if taken.builtin else 'package ' + taken.package} {name!r}")
        if name in RESERVED_SECTIONS:
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: {name!r} is a profile section of mbabench")
        if name == "all":
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: 'all' means every built-in policy "
                                "in `sweep --policies`")
        if spec.config is not None and not dataclasses.is_dataclass(spec.config):
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: config must be a dataclass, "
                                f"got {spec.config!r}")
        if not callable(spec.build):
            raise MbabenchError(f"policy plug-in {name!r} from package {package}: build is not callable")
        spec = dataclasses.replace(spec, package=package, version=version, reference=reference,
                                   object_motion=False, host="")
        self._add(spec)
        return spec

    def load_entry_points(self) -> None:
        """Import every installed plug-in once; one that fails is remembered (`failures`), not raised, so
        that a broken package stops only the commands that name it."""
        if self.loaded_entry_points:
            return
        self.loaded_entry_points = True
        for ep in sorted(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            try:
                self.load_entry_point(ep)
            except MbabenchError as e:
                self.failures[ep.name] = str(e)

    def load_entry_point(self, ep) -> PolicySpec:
        package = ep.dist.name if ep.dist is not None else ep.module
        version = ep.dist.version if ep.dist is not None else "unknown"
        try:
            obj = ep.load()
        except (Exception, SystemExit) as e:  # any exception, reported in one line; SystemExit: an argparse at import
            raise MbabenchError(f"policy plug-in {ep.name!r} from package {package} failed to import "
                                f"({type(e).__name__}: {_first_line(e)}); fix or uninstall the package") from None
        if isinstance(obj, PolicySpec) and obj.name != ep.name:
            raise MbabenchError(f"policy plug-in {ep.name!r} from package {package}: its entry point names "
                                f"policy {obj.name!r}; the two names must be the same")
        return self.register(obj, package, version, f"{ep.value}")

    def load_reference(self, reference: str) -> PolicySpec:
        """`package.module:NAME` -> the PolicySpec it names, registered (again: a no-op)."""
        module, sep, attr = reference.partition(":")
        if not sep or not module or not attr:
            raise MbabenchError(f"policy reference {reference!r}: expected package.module:NAME")
        variant = attr.endswith(MBA_SUFFIX)  # pkg.module:NAME_mba: MBA around the host NAME names
        host_ref = f"{module}:{attr[: -len(MBA_SUFFIX)]}" if variant else reference
        for spec in self.specs.values():
            if spec.reference == host_ref and not spec.object_motion:
                return self._variant_of(spec, reference) if variant else spec
        try:
            mod = importlib.import_module(module)
            obj = getattr(mod, host_ref.partition(":")[2])
        except (Exception, SystemExit) as e:
            raise MbabenchError(f"policy reference {reference!r} (package {module.partition('.')[0]}) failed to import "
                                f"({type(e).__name__}: {_first_line(e)})") from None
        package, version = _package_of(module)
        spec = self.register(obj, package, version, host_ref)
        _export_reference(host_ref)
        return self._variant_of(spec, reference) if variant else spec

    def _variant_of(self, spec: PolicySpec, reference: str) -> PolicySpec:
        if not spec.mba_host:
            raise MbabenchError(f"policy reference {reference!r}: {spec.name!r} from package {spec.package} "
                                "is not an MBA host (mba_host=False)")
        return self.specs[spec.name + MBA_SUFFIX]


def _export_reference(reference: str) -> None:
    """A reference loaded here is loaded in the processes this one starts too (a sweep's workers)."""
    refs = [r for r in os.environ.get(REFERENCES_ENV, "").split(",") if r]
    if reference not in refs:
        os.environ[REFERENCES_ENV] = ",".join([*refs, reference])


def resolve_recorded(name: str, origin: dict | None) -> PolicySpec:
    """The policy a run folder was made with: its name, loaded from its recorded reference if need be."""
    reg = get_registry()
    if name not in reg.specs and origin and origin.get("reference"):
        reg.load_reference(origin["reference"])
    return resolve_policy(name)


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0][:200] if text else ""


def _package_of(module: str) -> tuple[str, str]:
    """The installed distribution that provides `module` (its top-level package and version when none does)."""
    top = module.partition(".")[0]
    dists = importlib.metadata.packages_distributions().get(top, [])
    if dists:
        return dists[0], _distribution_version(dists[0])
    mod = importlib.import_module(top)
    return top, str(getattr(mod, "__version__", "unknown"))


_REGISTRY: Registry | None = None


def get_registry() -> Registry:
    """The process's registry, with every installed plug-in and every MBABENCH_POLICIES reference loaded."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = Registry()
    reg = _REGISTRY
    reg.load_entry_points()
    for ref in filter(None, (r.strip() for r in os.environ.get(REFERENCES_ENV, "").split(","))):
        reg.load_reference(ref)
    return reg


def reset_registry() -> None:
    """Forget the plug-ins loaded so far (tests install and remove them)."""
    global _REGISTRY
    _REGISTRY = None


def builtin_specs() -> dict[str, PolicySpec]:
    """dp, dp_mba, dp3, dp3_mba (no plug-in is imported): what `all` means in a sweep, whatever is installed."""
    return dict(Registry().specs)


def builtin_names() -> tuple[str, ...]:
    return tuple(builtin_specs())


def resolve_policy(name: str) -> PolicySpec:
    """A policy name or a `package.module:NAME` reference -> its spec (the reference loaded first)."""
    reg = get_registry()
    if ":" in name:
        return reg.load_reference(name)
    base = name[: -len(MBA_SUFFIX)] if name.endswith(MBA_SUFFIX) else name
    if name in reg.specs and not reg.specs[name].builtin and base in reg.failures:
        # two installed packages offer the name: which one loaded first is entry-point order, not the user's choice
        raise MbabenchError(f"policy {name!r} is ambiguous: package {reg.specs[name].package} registers it, but "
                            f"{reg.failures[base]}; uninstall one of the two")
    if name not in reg.specs:
        for key in (name, base):
            if key in reg.failures:
                raise MbabenchError(reg.failures[key])
        host = reg.specs.get(base) if base != name else None
        if host is not None:
            raise MbabenchError(f"policy {name!r}: {base!r} from package {host.package} is not an MBA host "
                                "(mba_host=False), so it has no +MBA variant")
        raise MbabenchError(f"unknown policy {name!r}; expected one of {', '.join(reg.specs)} "
                            "(or package.module:NAME of a plug-in)")
    return reg.specs[name]


def plugin_sections() -> dict[str, PolicySpec]:
    """Plug-ins with settings of their own: the profile sections they add, in registration order."""
    return {n: s for n, s in get_registry().specs.items() if s.config is not None and not s.builtin}
