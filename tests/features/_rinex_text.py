"""Helpers of the RINEX reader tests: a header line with its label in columns 61-80, and a
test file written byte for byte."""


def header_line(text: str, label: str) -> str:
    """A RINEX header line: ``text`` in columns 1-60, ``label`` after it."""
    return f"{text:<60}{label}\n"


def write_file(tmp_path, text: str, name: str = "x.obs"):
    """``text`` written to ``tmp_path / name`` as Latin-1 bytes (one byte per character, so
    a test can place any byte); the path."""
    p = tmp_path / name
    p.write_bytes(text.encode("latin-1"))
    return p


#: the 30 numbers of one GPS LNAV record (satellite clock, then 7 orbit lines of 4)
NAV_VALUES = ("-3.328546881676D-06", "-8.526512829121D-12", " 0.000000000000D+00",
              " 1.100000000000D+02", "-4.709375000000D+01", " 4.164458999867D-09",
              " 2.214944693794D+00", "-2.458691596985D-06", " 8.707020082511D-03",
              " 4.800036549568D-06", " 5.153657373428D+03", " 5.616000000000D+05",
              "-9.685754776001D-08", "-2.355786246810D+00", "-8.568167686462D-08",
              " 9.752761803733D-01", " 2.955312500000D+02", " 6.931059621197D-01",
              "-8.031048714940D-09", "-3.910877396236D-10", " 1.000000000000D+00",
              " 2.051000000000D+03", " 0.000000000000D+00", " 2.000000000000D+00",
              " 0.000000000000D+00", " 5.587935447693D-09", " 1.100000000000D+02",
              " 5.544180000000D+05", " 4.000000000000D+00", " 0.000000000000D+00")


def gps_nav_file(version: float, values=NAV_VALUES, prn: str = "01") -> str:
    """A GPS navigation file of one LNAV record (8 lines) in a RINEX 2 or 3 layout;
    ``prn``: the satellite field as written (two digits, or a test's bad one)."""
    v3 = version >= 3
    text = (header_line(f"{version:9.2f}           N: GNSS NAV DATA    G: GPS",
                        "RINEX VERSION / TYPE")
            + header_line("", "END OF HEADER"))
    if v3:
        text += f"G{prn} 2019 04 27 12 00 00" + "".join(values[:3]) + "\n"
    else:
        text += f"{prn:>2} 19  4 27 12  0  0.0" + "".join(values[:3]) + "\n"
    for k in range(7):
        text += ("    " if v3 else "   ") + "".join(values[3 + 4 * k:7 + 4 * k]) + "\n"
    return text
