// Step 8, export: the open session's dataset and calibration files and the
// calibration report (no links without a session, or without a
// calibration for the report).

import { $, latestCalibration, onView, state, url } from "./api.js";

onView((v) => {
  for (const [id, file] of [["export-dataset", "dataset.json"], ["export-calibration", "calibration.json"]]) {
    const a = $(id);
    if (v) a.href = url(`/api/sessions/${state.session}/${file}`);
    else a.removeAttribute("href");
  }
  // The report is the planar model's: none for a 3-D calibration.
  const latest = latestCalibration(v);
  const r = $("export-report");
  if (latest && !latest.three_d) r.href = url(`/api/sessions/${state.session}/calibrations/latest/report.html`);
  else r.removeAttribute("href");
});
