// Step 8, export: the open session's dataset and calibration files and the
// calibration report (no links without a session, or without a
// calibration for the report).

import { $, onView, state, url } from "./api.js";

onView((v) => {
  for (const [id, file] of [["export-dataset", "dataset.json"], ["export-calibration", "calibration.json"]]) {
    const a = $(id);
    if (v) a.href = url(`/api/sessions/${state.session}/${file}`);
    else a.removeAttribute("href");
  }
  const r = $("export-report");
  if (v && v.calibrations.length) r.href = url(`/api/sessions/${state.session}/calibrations/latest/report.html`);
  else r.removeAttribute("href");
});
