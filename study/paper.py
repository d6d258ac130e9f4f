"""The paper's published numbers, kept in one place so every report shows them beside ours.

Source: the paper's Tables 1-3 and Section 4 (SC03, GT-Suite plant). These are quoted, never
computed, and never passed off as ours.
"""

from __future__ import annotations

BASELINE = {"rmse_c": 6.27, "energy_total_kj": 1262.8, "clutch_changes_per_min": 0.0}

#: Eq. 37: the weight ranges the paper's Section 4.1 sensitivity assessment chose on its plant,
#: (low, high) per studied weight. configs/paper samples them; acstudy ranges holds the other
#: weights at their geometric centres while it sweeps one.
EQ37_RANGES = {"k_dpic": (1.0, 1000.0), "k_tair": (1.0, 50.0), "k_w": (1.0, 50.0)}

#: Table 2 (performance) and Table 3 (weights): POI -> scenario -> values; None where the
#: paper has no entry (clutch-only POI 1).
POINTS_OF_INTEREST = {
    1: {"full": {"rmse_c": 4.10, "energy_total_kj": 998.6, "clutch_changes_per_min": 0.0,
                 "k_tair": 1.0, "k_w": 35.3, "k_dpic": 956.4},
        "clutch-only": None},
    2: {"full": {"rmse_c": 4.10, "energy_total_kj": 872.1, "clutch_changes_per_min": 0.20,
                 "k_tair": 3.8, "k_w": 28.7, "k_dpic": 371.5},
        "clutch-only": {"rmse_c": 4.38, "energy_total_kj": 894.7, "clutch_changes_per_min": 0.20,
                        "k_tair": 0.5, "k_w": 18.1, "k_dpic": 53.4}},
    3: {"full": {"rmse_c": 4.35, "energy_total_kj": 827.6, "clutch_changes_per_min": 1.01,
                 "k_tair": 7.2, "k_w": 35.6, "k_dpic": 837.1},
        "clutch-only": {"rmse_c": 4.40, "energy_total_kj": 891.7, "clutch_changes_per_min": 1.01,
                        "k_tair": 0.8, "k_w": 20.0, "k_dpic": 223.5}},
    4: {"full": {"rmse_c": 4.46, "energy_total_kj": 797.3, "clutch_changes_per_min": 2.03,
                 "k_tair": 5.8, "k_w": 4.7, "k_dpic": 624.4},
        "clutch-only": {"rmse_c": 4.41, "energy_total_kj": 882.9, "clutch_changes_per_min": 2.03,
                        "k_tair": 6.6, "k_w": 36.4, "k_dpic": 929.3}},
    5: {"full": {"rmse_c": 4.22, "energy_total_kj": 797.0, "clutch_changes_per_min": 10.7,
                 "k_tair": 22.4, "k_w": 3.1, "k_dpic": 551.4},
        "clutch-only": {"rmse_c": 4.25, "energy_total_kj": 864.9, "clutch_changes_per_min": 10.7,
                        "k_tair": 16.4, "k_w": 35.4, "k_dpic": 563.3}},
    6: {"full": {"rmse_c": 4.44, "energy_total_kj": 788.2, "clutch_changes_per_min": 16.2,
                 "k_tair": 32.0, "k_w": 15.6, "k_dpic": 37.7},
        "clutch-only": {"rmse_c": 4.46, "energy_total_kj": 850.4, "clutch_changes_per_min": 16.2,
                        "k_tair": 49.5, "k_w": 12.4, "k_dpic": 51.8}},
}

#: Fuel-economy reading of the paper's discussion: 9.8 L/100 km without A/C, ~1.0 L/100 km
#: for the A/C, and a 37.6 % A/C energy saving read as 10.8 -> 10.4 L/100 km.
FUEL_WITHOUT_AC_L_PER_100KM = 9.8
FUEL_FOR_AC_L_PER_100KM = 1.0


def table3_weight_sets() -> list[tuple[int, str, dict[str, float]]]:
    """(POI, scenario, weights) for every weight set of Table 3."""
    out = []
    for poi, entry in POINTS_OF_INTEREST.items():
        for scenario, values in entry.items():
            if values is not None:
                out.append((poi, scenario, {k: values[k] for k in ("k_tair", "k_w", "k_dpic")}))
    return out


def fuel_with_ac_l_per_100km(energy_saving_fraction: float) -> float:
    """The paper's reading: the A/C's 1.0 L/100 km shrinks in proportion to its energy."""
    return FUEL_WITHOUT_AC_L_PER_100KM + FUEL_FOR_AC_L_PER_100KM * (1.0 - energy_saving_fraction)
