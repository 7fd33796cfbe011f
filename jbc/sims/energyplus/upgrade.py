"""Turn the published EnergyPlus 9.5 Energym model into EnergyPlus 25.2 input.

EnergyPlus ships transition programs, no registry package does; this module
does, for this model only, what they would do, plus one step of its own: the
FMU co-simulation objects become plain `Schedule:Constant` schedules that a
co-simulation sets through the EnergyPlus API (actuator ``Schedule:Constant``
/ ``Schedule Value``), and the FMU outputs become a list of API output
variables.

Edits (from comparing the 9.5 and 25.2 IDD files class by class):

* ``BuildingSurface:Detailed``: a blank ``Space Name`` inserted after the zone
  name (field 4).
* ``InternalMass``: a blank ``Space or SpaceList Name`` inserted after the zone
  name (field 3).
* ``GroundHeatExchanger:System``: three blank fields (g-function method, sizing
  object type and name) after the response-factors name (field 9).
* ``People``: the mean radiant temperature option ``ZoneAveraged`` is named
  ``EnclosureAveraged`` (field 12).
* ``Version``: ``25.2``.
* ``ExternalInterface:FunctionalMockupUnitExport:To:Schedule`` becomes a
  ``Schedule:Constant`` (name, schedule type limits, initial value) in its
  place; ``...:From:Variable`` objects and the ``ExternalInterface`` object are
  removed. Both are listed in the returned interface.

The upgrade is deliberately conservative: it refuses any object class that
is neither edited above nor in `UNCHANGED_CLASSES`, the classes of the two
published Energym Apartments models (``th`` and ``pump``) whose fields jbc
knows to mean the same in 9.5 and 25.2 for these models. A class outside
that set may have changed; jbc does not guess.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from jbc.sims.energyplus.idf import Idf, IdfObject, _write_atomic

SOURCE_VERSION = "9.5"
TARGET_VERSION = "25.2"

UNCHANGED_CLASSES = frozenset({
    "AvailabilityManager:Scheduled", "AvailabilityManagerAssignmentList", "Branch", "BranchList",
    "Building", "Coil:Cooling:Water", "Coil:Heating:Water", "CondenserEquipmentList",
    "CondenserEquipmentOperationSchemes", "CondenserLoop", "Connector:Mixer", "Connector:Splitter",
    "ConnectorList", "Construction", "ConvergenceLimits", "CurrencyType", "Curve:Cubic",
    "Curve:Exponent", "Curve:Linear", "Curve:QuadLinear", "Curve:RectangularHyperbola2",
    "Daylighting:Controls", "Daylighting:ReferencePoint", "DesignSpecification:OutdoorAir",
    "DesignSpecification:ZoneAirDistribution", "DistrictCooling", "ElectricEquipment",
    "ElectricLoadCenter:Distribution", "ElectricLoadCenter:Generators",
    "ElectricLoadCenter:Inverter:Simple", "ElectricLoadCenter:Storage:Battery",
    "ElectricLoadCenter:Storage:Converter", "EnergyManagementSystem:Actuator",
    "EnergyManagementSystem:GlobalVariable", "EnergyManagementSystem:OutputVariable",
    "EnergyManagementSystem:Program", "EnergyManagementSystem:ProgramCallingManager",
    "EnergyManagementSystem:Sensor", "EnvironmentalImpactFactors", "Fan:VariableVolume",
    "FenestrationSurface:Detailed", "FluidProperties:GlycolConcentration", "Generator:Photovoltaic",
    "GlobalGeometryRules", "GroundHeatExchanger:ResponseFactors",
    "GroundHeatExchanger:Vertical:Properties", "HeatBalanceAlgorithm",
    "HeatPump:WaterToWater:EquationFit:Heating", "Lights", "Material", "Material:AirGap", "NodeList",
    "OutdoorAir:Mixer", "OutdoorAir:NodeList", "Output:Constructions", "Output:Diagnostics",
    "Output:EnergyManagementSystem", "Output:Surfaces:List", "Output:Table:SummaryReports",
    "Output:Variable", "Output:VariableDictionary", "OutputControl:ReportingTolerances",
    "OutputControl:Table:Style", "PhotovoltaicPerformance:Simple", "Pipe:Adiabatic",
    "PlantEquipmentList", "PlantEquipmentOperation:CoolingLoad", "PlantEquipmentOperation:HeatingLoad",
    "PlantEquipmentOperation:Uncontrolled", "PlantEquipmentOperationSchemes", "PlantLoop",
    "Pump:ConstantSpeed", "Pump:VariableSpeed", "RunPeriod", "Schedule:Compact",
    "Schedule:Day:Interval", "Schedule:Day:List", "Schedule:Week:Daily", "Schedule:Year",
    "ScheduleTypeLimits", "SetpointManager:FollowGroundTemperature", "SetpointManager:Scheduled",
    "Shading:Building:Detailed", "ShadowCalculation", "SimulationControl", "Site:GroundReflectance",
    "Site:GroundReflectance:SnowModifier", "Site:GroundTemperature:BuildingSurface",
    "Site:GroundTemperature:Deep", "Site:GroundTemperature:FCfactorMethod",
    "Site:GroundTemperature:Shallow", "Site:GroundTemperature:Undisturbed:KusudaAchenbach",
    "Site:Location", "Site:WaterMainsTemperature", "Sizing:Parameters", "Sizing:Plant", "Sizing:Zone",
    "SizingPeriod:DesignDay", "SurfaceConvectionAlgorithm:Inside", "SurfaceConvectionAlgorithm:Outside",
    "ThermostatSetpoint:DualSetpoint", "Timestep", "WaterHeater:Sizing", "WaterHeater:Stratified",
    "WaterUse:Connections", "WaterUse:Equipment", "WindowMaterial:SimpleGlazingSystem", "Zone",
    "ZoneCapacitanceMultiplier:ResearchSpecial", "ZoneControl:Thermostat",
    "ZoneHVAC:EquipmentConnections", "ZoneHVAC:EquipmentList", "ZoneHVAC:FourPipeFanCoil",
    "ZoneInfiltration:DesignFlowRate", "ZoneList",
})

FMU_INTERFACE = "ExternalInterface"
FMU_TO_SCHEDULE = "ExternalInterface:FunctionalMockupUnitExport:To:Schedule"
FMU_FROM_VARIABLE = "ExternalInterface:FunctionalMockupUnitExport:From:Variable"

Edit = Callable[[IdfObject], bool]


def _insert_blank(index: int, *labels: str) -> Edit:
    """An edit inserting one blank field per label at ``index`` (padding shorter objects)."""

    def edit(obj: IdfObject) -> bool:
        if len(obj.fields) < index:
            obj.set(index - 1, obj.get(index - 1))
        for label in reversed(labels):
            obj.insert(index, "", label)
        return True

    return edit


def _rename_option(index: int, old: str, new: str) -> Edit:
    """An edit renaming the choice ``old`` of field ``index`` to ``new``."""

    def edit(obj: IdfObject) -> bool:
        if obj.get(index).lower() != old.lower():
            return False
        obj.set(index, new)
        return True

    return edit


def _set_version(obj: IdfObject) -> bool:
    obj.set(0, TARGET_VERSION)
    obj.comments[0] = obj.comments[0] or "Version Identifier"
    return True


EDITS: dict[str, Edit] = {
    "Version": _set_version,
    "BuildingSurface:Detailed": _insert_blank(4, "Space Name"),
    "InternalMass": _insert_blank(3, "Space or SpaceList Name"),
    "GroundHeatExchanger:System": _insert_blank(
        9, "g-Function Calculation Method", "GHE:Vertical:Sizing Object Type", "GHE:Vertical:Sizing Object Name"),
    "People": _rename_option(12, "ZoneAveraged", "EnclosureAveraged"),
}
RULE_CLASSES = frozenset(EDITS) | {FMU_INTERFACE, FMU_TO_SCHEDULE, FMU_FROM_VARIABLE}

_EDITS = {cls.lower(): edit for cls, edit in EDITS.items()}
_KNOWN = {cls.lower() for cls in UNCHANGED_CLASSES | RULE_CLASSES}


def upgrade_idf(idf: Idf, *, schedule_type_limits: str = "Any Number") -> tuple[Idf, dict]:
    """The 25.2 model of a 9.5 Energym model, and its co-simulation interface.

    Args:
        idf: an EnergyPlus 9.5 model; it is left unchanged.
        schedule_type_limits: the ``ScheduleTypeLimits`` name given to a former
            FMU input whose own type limits field is blank (a bare
            ``ScheduleTypeLimits`` of that name is added when the model has none).

    Returns:
        ``(upgraded, interface)``: a new `Idf`, and ``{"inputs": [{"fmu_name",
        "schedule", "initial"}], "outputs": [{"fmu_name", "key", "variable"}]}``
        in file order (which schedule each FMU input sets and its initial value;
        which output variable each FMU output read).

    Raises:
        ValueError: the model is not version 9.5, holds a class jbc has no rule
            for, or holds an FMU object it cannot convert.
    """
    upgraded, interface, _ = _upgrade(idf, schedule_type_limits)
    return upgraded, interface


def upgrade_file(src: str | os.PathLike, dst: str | os.PathLike, *,
                 schedule_type_limits: str = "Any Number") -> dict:
    """Upgrade the IDF ``src`` to ``dst``, with ``<stem>.interface.json`` beside it; returns the interface."""
    src, dst = Path(src), Path(dst)
    upgraded, interface, counts = _upgrade(Idf.read(src), schedule_type_limits)
    upgraded.write(dst, header=_header(src, counts, interface))
    _write_atomic(dst.with_name(f"{dst.stem}.interface.json"), json.dumps(interface, indent=1) + "\n", "utf-8")
    return interface


def _upgrade(idf: Idf, schedule_type_limits: str) -> tuple[Idf, dict, Counter]:
    _check_version(idf)
    _check_classes(idf)
    objects: list[IdfObject] = []
    inputs: list[dict] = []
    outputs: list[dict] = []
    counts: Counter = Counter()
    fallback_used = False
    for old in idf.objects:
        obj = IdfObject(old.cls, list(old.fields), list(old.comments))
        if obj.is_a(FMU_TO_SCHEDULE):
            objects.append(_schedule_constant(obj, schedule_type_limits))
            fallback_used |= not obj.get(1)
            inputs.append(_fmu_input(obj))
        elif obj.is_a(FMU_FROM_VARIABLE):
            outputs.append(_fmu_output(obj))
        elif obj.is_a(FMU_INTERFACE):
            _check_fmu_export(obj)
        else:
            edit = _EDITS.get(obj.cls.lower())
            if edit is not None and edit(obj):
                counts[obj.cls] += 1
            objects.append(obj)
    upgraded = Idf(objects)
    if fallback_used:
        _ensure_type_limits(upgraded, schedule_type_limits)
    return upgraded, {"inputs": inputs, "outputs": outputs}, counts


def _check_version(idf: Idf) -> None:
    found = idf.version
    if found.split(".")[:2] != SOURCE_VERSION.split("."):
        raise ValueError(f"the model is EnergyPlus version {found!r}; upgrade_idf expects version {SOURCE_VERSION!r} "
                         f"(it turns {SOURCE_VERSION} input into {TARGET_VERSION} input)")


def _check_classes(idf: Idf) -> None:
    unknown = {cls: n for cls, n in idf.class_counts().items() if cls.lower() not in _KNOWN}
    if unknown:
        listed = ", ".join(f"{cls} ({n} object{'s' * (n > 1)})" for cls, n in sorted(unknown.items()))
        raise ValueError(f"jbc has no EnergyPlus {SOURCE_VERSION} -> {TARGET_VERSION} rule for class {listed}; "
                         "it only upgrades classes known to be unchanged (UNCHANGED_CLASSES) or edited (EDITS)")


def _check_fmu_export(obj: IdfObject) -> None:
    if obj.name.lower() != "functionalmockupunitexport":
        raise ValueError(f"ExternalInterface {obj.name!r}: jbc only converts FunctionalMockupUnitExport interfaces")


def _schedule_constant(obj: IdfObject, schedule_type_limits: str) -> IdfObject:
    """``Schedule:Constant`` (name, type limits, initial value) replacing an FMU ``To:Schedule``."""
    name, limits, _, initial = (obj.get(i) for i in range(4))
    if not name or not initial:
        raise ValueError(f"{obj.cls} {name!r}: a schedule name and an initial value are required")
    return IdfObject("Schedule:Constant", [name, limits or schedule_type_limits, initial],
                     ["Name", "Schedule Type Limits Name", "Hourly Value"])


def _fmu_input(obj: IdfObject) -> dict:
    try:
        initial = float(obj.get(3))
    except ValueError:
        raise ValueError(f"{obj.cls} {obj.name!r}: initial value {obj.get(3)!r} is not a number") from None
    return {"fmu_name": obj.get(2), "schedule": obj.name, "initial": initial}


def _fmu_output(obj: IdfObject) -> dict:
    return {"fmu_name": obj.get(2), "key": obj.get(0), "variable": obj.get(1)}


def _ensure_type_limits(idf: Idf, name: str) -> None:
    if idf.find("ScheduleTypeLimits", name) is not None:
        return
    limits = idf.objects_of("ScheduleTypeLimits")
    idf.add(IdfObject("ScheduleTypeLimits", [name], ["Name"]), after=limits[-1] if limits else None)


def _header(src: Path, counts: Counter, interface: dict) -> list[str]:
    lines = [f"Upgraded from EnergyPlus {SOURCE_VERSION} ({src.name}) to {TARGET_VERSION}",
             "by jbc.sims.energyplus.upgrade."]
    lines += [f"edited {n:4d} x {cls}" for cls, n in sorted(counts.items())]
    lines.append(f"replaced {len(interface['inputs'])} FMU To:Schedule by Schedule:Constant, removed "
                 f"{len(interface['outputs'])} FMU From:Variable and the ExternalInterface object")
    return lines
