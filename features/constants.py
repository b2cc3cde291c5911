"""Physical and GNSS system constants (SI units; sources: IS-GPS-200, BDS-SIS-ICD, Galileo OS-SIS-ICD, WGS-84)."""

from __future__ import annotations

import math

C_MPS = 299792458.0                  # speed of light, m/s
OMEGA_E_RADPS = 7.2921151467e-5      # WGS-84 / IS-GPS-200 Earth rotation rate, rad/s
OMEGA_E_BDS_RADPS = 7.2921150e-5     # CGCS2000 Earth rotation rate, rad/s

GM_GPS = 3.986005e14                 # m^3/s^2 (IS-GPS-200)
GM_BDS = 3.986004418e14              # m^3/s^2 (CGCS2000)
GM_GAL = 3.986004418e14              # m^3/s^2 (Galileo OS-SIS-ICD)

F_L1_HZ = 1575.42e6                  # GPS L1 / QZSS L1 / Galileo E1 / SBAS
F_B1I_HZ = 1561.098e6                # BeiDou B1I
F_E1_HZ = 1575.42e6                  # Galileo E1
F_E5B_HZ = 1207.14e6                 # Galileo E5b
F_L2_HZ = 1227.60e6                  # GPS L2
F_G1_BASE_HZ = 1602.0e6              # GLONASS G1 centre (FDMA: + k * 562.5 kHz)
F_L5_HZ = 1176.45e6                  # GPS L5 / Galileo E5a / BeiDou B2a / QZSS L5
# carrier of each RINEX 3 band per system (GLONASS G1 and G2 depend on the FDMA channel:
# features.glonass.glonass_g1_hz)
BAND_FREQUENCY_HZ = {
    "G": {"1": F_L1_HZ, "2": F_L2_HZ, "5": F_L5_HZ},
    "J": {"1": F_L1_HZ, "2": F_L2_HZ, "5": F_L5_HZ},
    "S": {"1": F_L1_HZ, "5": F_L5_HZ},
    "E": {"1": F_E1_HZ, "5": F_L5_HZ, "7": F_E5B_HZ},
    "C": {"1": F_L1_HZ, "2": F_B1I_HZ, "5": F_L5_HZ, "7": F_E5B_HZ},
}

WGS84_A_M = 6378137.0                # semi-major axis, m
WGS84_F = 1.0 / 298.257223563        # flattening
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared

F_REL_GPS = -2.0 * math.sqrt(GM_GPS) / C_MPS ** 2   # relativistic constant, s/sqrt(m)
F_REL_BDS = -2.0 * math.sqrt(GM_BDS) / C_MPS ** 2
F_REL_GAL = -2.0 * math.sqrt(GM_GAL) / C_MPS ** 2

SECONDS_PER_WEEK = 604800.0
SECONDS_PER_DAY = 86400.0
GPS_BDS_OFFSET_S = 14.0              # BDT = GPST - 14 s
BDS_WEEK_OFFSET = 1356               # BDT week = GPS week - 1356
GPS_GST_OFFSET_S = 0.0               # GST is aligned to GPST (weeks numbered alike in RINEX)

GNSS_LETTERS = ("G", "R", "E", "C", "J", "S", "I")

# GLONASS (ICD GLONASS 5.1, PZ-90.11): broadcast orbits are integrated with these constants
GM_GLO = 3.9860044e14                # m^3/s^2
J2_GLO = 1.0826257e-3                # second zonal harmonic
RE_GLO_M = 6378136.0                 # equatorial radius, m
OMEGA_E_GLO_RADPS = 7.292115e-5      # Earth rotation rate, rad/s
F_G1_STEP_HZ = 562.5e3               # G1 FDMA channel spacing
