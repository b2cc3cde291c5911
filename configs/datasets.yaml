# The dataset catalog: one entry per dataset name used on the command line.
# Paths are relative to the data directory (--data-dir, else $GNSS_OUTLIERS_DATA).
# Sequences are named time windows in seconds from the dataset's first epoch.
# `reader` names a catalog reader (features/readers/__init__.py: READERS), which says the file
# roles it requires and accepts and the `options` it takes. receiver / place / city are the
# dataset's properties (cross-evaluation groups by them; the features table carries them).
# `drive` names the recording: datasets recorded together, on one vehicle at one time, share
# one (the three UrbanNav 2021 receivers of a place; the three preprocessings of the smartLoc
# Berlin drive). No out-of-distribution split trains on a dataset of its test set's drive;
# time blocks cut every dataset of a drive at the same GPS times. Unset: a drive of its own.
datasets:
  urbannav_hk_tst:
    reader: rinex
    receiver: ublox_m8t
    place: hk_tst
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL), as shipped in GraphGNSSLib (GPLv3 repository); cite UrbanNav"
    description: UrbanNav Hong Kong Tsim Sha Tsui, u-blox M8T, 1 Hz, deep urban (2019-04-28)
    source: >-
      UrbanNav-HK-Data20190428 (PolyU IPNL), as shipped in github.com/weisongwen/GraphGNSSLib,
      folder global_fusion/dataset/gps_solution_TST
    files:
      obs: urbannav_hk_tst_20190428/COM3_190428_124409.obs
      nav: [urbannav_hk_tst_20190428/hksc1180.19n, urbannav_hk_tst_20190428/hksc1180.19b]
      ground_truth: urbannav_hk_tst_20190428/groundTruth_TST.csv
    constellations: [G, C]
    # the whole file (TOW 45874-47633 of GPS week 2051; ingest keeps the epochs inside);
    # ground truth covers TOW 46701-47185 only
    time_span_gps_s: [1240490674.0, 1240492433.0]
    sequences:
      tst_gt_first_half: [827.0, 1070.0]
      tst_gt_second_half: [1070.0, 1312.0]
  smartloc_berlin:
    reader: librsf
    receiver: ublox_m8t
    place: berlin_potsdamer_platz
    city: berlin
    licence: "CC BY-SA 4.0 (smartLoc, TU Chemnitz)"
    drive: smartloc_berlin_potsdamer_platz
    description: smartLoc Berlin Potsdamer Platz, libRSF preprocessing, ~5 Hz, GPS+GLONASS, dense urban
    source: >-
      smartLoc (TU Chemnitz, CC BY-SA 4.0) via github.com/TUC-ProAut/libRSF datasets/smartLoc;
      raw table via github.com/serrHendrik/nlos_classifier data/berlin1_potsdamer_platz
    files:
      input: smartloc_berlin_potsdamer_platz/librsf/Berlin_Potsdamer_Platz_Input.txt
      ground_truth: smartloc_berlin_potsdamer_platz/librsf/Berlin_Potsdamer_Platz_GT.txt
      labels: smartloc_berlin_potsdamer_platz/raw_full/RXM-RAWX_CLEANED.csv
    constellations: [G, R]
    options:
      t0_gps_s: 1149246641.7   # GPS week 1900, TOW 126641.7: libRSF t = 0, found by matching pseudoranges with the raw file
    sequences:
      berlin_first_half: [0.0, 142.0]
      berlin_second_half: [142.0, 290.0]
  smartloc_berlin_full:
    reader: smartloc_raw
    receiver: ublox_m8t
    place: berlin_potsdamer_platz
    city: berlin
    licence: "CC BY-SA 4.0 (smartLoc, TU Chemnitz)"
    drive: smartloc_berlin_potsdamer_platz
    description: >-
      smartLoc Berlin Potsdamer Platz from the raw files, 5 Hz, GPS+GLONASS, dense urban: RINEX
      2.11 + broadcast orbits, NovAtel truth, odometry, the city-model NLOS label of every
      measurement
    source: >-
      smartLoc (TU Chemnitz, CC BY-SA 4.0): RINEX via github.com/TUC-ProAut/GraphGNSSLib
      gnss_preprocessor/dataset/smartLoc/Berlin_Potsdamer_Platz (navigation from the IGS), raw
      tables via github.com/serrHendrik/nlos_classifier data/berlin1_potsdamer_platz
    files:
      obs: smartloc_berlin_potsdamer_platz/rinex/Berlin_Potsdamer_Platz.obs
      nav: [smartloc_berlin_potsdamer_platz/rinex/brdc1580.16n,
            smartloc_berlin_potsdamer_platz/rinex/brdc1580.16g]
      ground_truth: smartloc_berlin_potsdamer_platz/raw_full/NAV-POSLLH.csv
      velocity: smartloc_berlin_potsdamer_platz/raw_full/VELOCITY.csv
      yaw_rate: smartloc_berlin_potsdamer_platz/raw_full/YAWRATE.csv
      labels: smartloc_berlin_potsdamer_platz/raw_full/RXM-RAWX_CLEANED.csv
    constellations: [G, R]
    sequences:
      berlin_first_half: [0.0, 142.0]
      berlin_second_half: [142.0, 290.0]
  smartloc_berlin_rtklib:
    reader: librsf
    receiver: ublox_m8t
    place: berlin_potsdamer_platz
    city: berlin
    licence: "CC BY-SA 4.0 (smartLoc, TU Chemnitz)"
    drive: smartloc_berlin_potsdamer_platz
    description: smartLoc Berlin Potsdamer Platz, RTKLIB preprocessing (range3 lines)
    source: smartLoc (TU Chemnitz, CC BY-SA 4.0) via github.com/TUC-ProAut/libRSF datasets/smartLoc-RTKLIB
    files:
      input: smartloc_berlin_potsdamer_platz/librsf_rtklib/Berlin_Potsdamer_Platz_RTK_Input.txt
      ground_truth: smartloc_berlin_potsdamer_platz/librsf_rtklib/Berlin_Potsdamer_Platz_RTK_GT.txt
    constellations: [G, R]
    options:
      t0_gps_s: 1149246641.7
    sequences:
      berlin_first_half: [0.0, 142.0]
      berlin_second_half: [142.0, 290.0]
  # UrbanNav Hong Kong 2021, one dataset per place and receiver. Truth: the SPAN-CPT file where
  # the place has one (TST, Whampoa): the tables' gt_* columns differ from it by more than 1 m
  # at 35-47 % of the u-blox / Xiaomi epochs and 97-100 % of the NovAtel ones (up to 9 m in
  # height), and the pseudorange residuals of LOS rows are smaller against SPAN in all six
  # files (docs/datasets.md); Mongkok has no SPAN file, so its gt_* columns are the truth.
  # Sequences split every receiver of a place at the same GPS time of week.
  urbannav_hk2021_tst_ublox:
    reader: urbannav2021
    receiver: ublox_f9p
    place: hk_tst
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_tst
    description: UrbanNav Hong Kong 2021 Tsim Sha Tsui, medium urban (2021-05-17), u-blox F9P, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/TST_ublox.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_TST_GT_raw.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G, C]
    sequences:
      hk2021_tst_first_half: [0.0, 393.0]
      hk2021_tst_second_half: [393.0, 800.0]
  urbannav_hk2021_tst_xiaomi:
    reader: urbannav2021
    receiver: xiaomi_mi8
    place: hk_tst
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_tst
    description: UrbanNav Hong Kong 2021 Tsim Sha Tsui, medium urban (2021-05-17), Xiaomi Mi 8 phone, GPS only, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/TST_xiaomi.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_TST_GT_raw.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G]
    sequences:
      hk2021_tst_first_half: [0.0, 380.0]
      hk2021_tst_second_half: [380.0, 800.0]
  urbannav_hk2021_tst_novatel:
    reader: urbannav2021
    receiver: novatel
    place: hk_tst
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_tst
    description: UrbanNav Hong Kong 2021 Tsim Sha Tsui, medium urban (2021-05-17), NovAtel, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/TST_novatel.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_TST_GT_raw.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G, C]
    sequences:
      hk2021_tst_first_half: [0.0, 235.0]
      hk2021_tst_second_half: [235.0, 800.0]
  urbannav_hk2021_wp_ublox:
    reader: urbannav2021
    receiver: ublox_f9p
    place: hk_wp
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_wp
    description: UrbanNav Hong Kong 2021 Whampoa, deep urban (2021-05-21), u-blox F9P, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/WP_ublox.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_whampoa.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G, C]
    sequences:
      hk2021_wp_first_half: [0.0, 769.0]
      hk2021_wp_second_half: [769.0, 1540.0]
  urbannav_hk2021_wp_xiaomi:
    reader: urbannav2021
    receiver: xiaomi_mi8
    place: hk_wp
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_wp
    description: UrbanNav Hong Kong 2021 Whampoa, deep urban (2021-05-21), Xiaomi Mi 8 phone, GPS only, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/WP_xiaomi.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_whampoa.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G]
    sequences:
      hk2021_wp_first_half: [0.0, 765.0]
      hk2021_wp_second_half: [765.0, 1540.0]
  urbannav_hk2021_wp_novatel:
    reader: urbannav2021
    receiver: novatel
    place: hk_wp
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_wp
    description: UrbanNav Hong Kong 2021 Whampoa, deep urban (2021-05-21), NovAtel, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/WP_novatel.csv
      span_truth: urbannav_hk_2021_labelled/ground_truth/UrbanNav_whampoa.txt
    options:
      gps_week: 2158
      truth: span
    constellations: [G, C]
    sequences:
      hk2021_wp_first_half: [0.0, 765.0]
      hk2021_wp_second_half: [765.0, 1540.0]
  urbannav_hk2021_mk_xiaomi:
    reader: urbannav2021
    receiver: xiaomi_mi8
    place: hk_mk
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_mk
    description: UrbanNav Hong Kong 2021 Mongkok, harsh urban (2021-05-18), Xiaomi Mi 8 phone, GPS only, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/MK_xiaomi.csv
    options:
      gps_week: 2158
    constellations: [G]
    sequences:
      hk2021_mk_first_half: [0.0, 1170.0]
      hk2021_mk_second_half: [1170.0, 2340.0]
  urbannav_hk2021_mk_novatel:
    reader: urbannav2021
    receiver: novatel
    place: hk_mk
    city: hong_kong
    licence: "UrbanNav (PolyU IPNL; MIT repository, other copies CC BY-NC-SA 4.0): research use, cite UrbanNav"
    drive: urbannav_hk2021_mk
    description: UrbanNav Hong Kong 2021 Mongkok, harsh urban (2021-05-18), NovAtel, 1 Hz, per-row 3-D-map LOS/NLOS labels
    source: >-
      UrbanNav (PolyU IPNL); labelled tables from github.com/ZhengdaoLI0602/FYP (Feature
      Extraction & CNN/LocalCopy), SPAN truth from github.com/IPNL-POLYU/UrbanNavDataset
    files:
      table: urbannav_hk_2021_labelled/csv/MK_novatel.csv
    options:
      gps_week: 2158
    constellations: [G, C]
    sequences:
      hk2021_mk_first_half: [0.0, 1170.0]
      hk2021_mk_second_half: [1170.0, 2340.0]
  gsdc2021_mtv_pixel5:
    reader: gsdc
    receiver: pixel5
    place: mountain_view
    city: mountain_view
    licence: "GSDC terms (Google), republished in an Apache-2.0 repository"
    description: >-
      Google Smartphone Decimeter Challenge 2021, 2021-04-28-US-MTV-1, Pixel 5 phone, suburban
      Mountain View, 1 Hz, GPS L1 C/A (only GPS navigation is there), threshold labels
    source: >-
      GSDC 2021 (Google; GSDC terms) as republished in github.com/AILocAR/androidGnss
      data/GSDC/SJC/2021-04-28-US-MTV-1/Pixel5
    files:
      obs: gsdc2021_mtv_pixel5/Pixel5_GnssLog.21o
      nav: [gsdc2021_mtv_pixel5/hour1180.21n]
      ground_truth: gsdc2021_mtv_pixel5/ground_truth.csv
      span: gsdc2021_mtv_pixel5/SPAN_Pixel5_10Hz.csv
    # the truth file's heights are SPAN's ellipsoidal heights + 63.18 m; the phone's WLS sits
    # 2.2 m from SPAN's (docs/datasets.md). L5 is on 3 satellites at most: L1 C/A positions.
    options:
      truth_height: span
    constellations: [G]
    sequences:
      mtv_first_half: [0.0, 993.0]
      mtv_second_half: [993.0, 2000.0]
  synthetic_dense:
    reader: synthetic
    receiver: synthetic
    place: synthetic_dense
    city: synthetic
    licence: "generated by the package (MIT)"
    description: generated dense urban drive (tall buildings, narrow streets; Hong Kong-like)
    source: generated by the package, no files needed
    constellations: [G, E, C]
    options:
      preset: synthetic_dense
      settings: {duration_s: 600, rate_hz: 1, seed: 1}
    sequences:
      dense_first_half: [0.0, 300.0]
      dense_second_half: [300.0, 600.0]
  synthetic_suburban:
    reader: synthetic
    receiver: synthetic
    place: synthetic_suburban
    city: synthetic
    licence: "generated by the package (MIT)"
    description: generated suburban drive (low buildings, wide streets; Berlin-like place)
    source: generated by the package, no files needed
    constellations: [G, E, C]
    options:
      preset: synthetic_suburban
      settings: {duration_s: 600, rate_hz: 1, seed: 2}
    sequences:
      suburban_first_half: [0.0, 300.0]
      suburban_second_half: [300.0, 600.0]
  synthetic_open:
    reader: synthetic
    receiver: synthetic
    place: synthetic_open
    city: synthetic
    licence: "generated by the package (MIT)"
    description: generated open-sky drive (sparse low buildings)
    source: generated by the package, no files needed
    constellations: [G, E, C]
    options:
      preset: synthetic_open
      settings: {duration_s: 600, rate_hz: 1, seed: 3}
    sequences:
      open_first_half: [0.0, 300.0]
      open_second_half: [300.0, 600.0]
