"""payloadctl: from flight logs of a multirotor with a suspended payload to identified models and swing-damping controllers.

The public API (docs/api.md has a tour)::

    import payloadctl as pc
    flight = pc.smooth(pc.read_flight("flight.parquet"))
    found = pc.search(flight, "dmdc", delays=range(2, 31), ranks=(2, 40))
    model = found.fit_selected(found.select("best"))
    runner = pc.Runner(pc.to_controller(model.model_))

Names resolve on first use (PEP 562), so `import payloadctl.runner` onboard loads numpy and
osqp only, and the CLI loads only what its command needs.
"""

__version__ = "0.1.0"

#: public name -> (module, attribute)
_API = {
    # flight, model, search and controller files
    "Flight": ("payloadctl.table", "Flight"),
    "read_flight": ("payloadctl.store.flight", "read_flight"),
    "write_flight": ("payloadctl.store.flight", "write_flight"),
    "read_model": ("payloadctl.store.model", "read_model"),
    "write_model": ("payloadctl.store.model", "write_model"),
    "read_search": ("payloadctl.store.search", "read_search"),
    "read_search_object": ("payloadctl.files", "read_search_object"),
    "read_controller": ("payloadctl.store.controller", "read_controller"),
    "write_controller": ("payloadctl.store.controller", "write_controller"),
    "read_profile": ("payloadctl.store.profile", "read_profile"),
    "write_profile": ("payloadctl.store.profile", "write_profile"),
    "read_mass_estimate": ("payloadctl.store.estimates", "read_mass_estimate"),
    "write_mass_estimate": ("payloadctl.store.estimates", "write_mass_estimate"),
    "read_length_estimate": ("payloadctl.store.estimates", "read_length_estimate"),
    "write_length_estimate": ("payloadctl.store.estimates", "write_length_estimate"),
    # preprocessing
    "smooth": ("payloadctl.smoothing", "smooth_flight"),
    # white box
    "estimate_mass": ("payloadctl.whitebox.mass", "estimate_mass"),
    "estimate_length": ("payloadctl.whitebox.length", "estimate_length"),
    "hover_samples": ("payloadctl.whitebox.mass", "hover_samples"),
    "estimate_payload_mass": ("payloadctl.whitebox.mass", "estimate_payload_mass"),
    "fft_length": ("payloadctl.whitebox.length", "fft_length"),
    "regression_length": ("payloadctl.whitebox.length", "regression_length"),
    "swing_model": ("payloadctl.whitebox.swing_estimate", "swing_model"),
    "estimate_swing": ("payloadctl.whitebox.swing_estimate", "estimate_swing"),
    # black box
    "DMDc": ("payloadctl.models.estimators", "DMDc"),
    "HAVOK": ("payloadctl.models.estimators", "HAVOK"),
    "LinearModel": ("payloadctl.linear", "LinearModel"),
    "Identification": ("payloadctl.linear", "Identification"),
    "search": ("payloadctl.models.search", "search"),
    "flight_windows": ("payloadctl.models.protocol", "flight_windows"),
    "Search": ("payloadctl.models.search", "Search"),
    "Selection": ("payloadctl.models.search", "Selection"),
    # control
    "to_controller": ("payloadctl.control.export", "to_controller"),
    "whitebox_model": ("payloadctl.control.export", "whitebox_model"),
    "ControllerWarning": ("payloadctl.control.export", "ControllerWarning"),
    "Runner": ("payloadctl.runner", "Runner"),
    # errors
    "PayloadctlError": ("payloadctl.errors", "PayloadctlError"),
    "DataError": ("payloadctl.errors", "DataError"),
    "SettingError": ("payloadctl.errors", "SettingError"),
    "WindowError": ("payloadctl.errors", "WindowError"),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'payloadctl' has no attribute {name!r}")
    import importlib

    module, attribute = _API[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
