// The tracked markers drawn over a camera image, shared by the live monitor
// and the run browser: each named, one not found written as a gap.
"use strict";

function drawTrackedMarkers(overlay, img, markers) {
  if (overlay.width !== img.naturalWidth) overlay.width = img.naturalWidth;
  if (overlay.height !== img.naturalHeight) overlay.height = img.naturalHeight;
  const g = overlay.getContext("2d");
  g.clearRect(0, 0, overlay.width, overlay.height);
  const w = img.naturalWidth;
  g.lineWidth = Math.max(2, w / 400);
  g.font = `${Math.max(14, w / 45)}px sans-serif`;
  ["climber", "subsatellite"].forEach((name, i) => {
    const m = markers[i];
    g.strokeStyle = g.fillStyle = i === 0 ? "#56b4e9" : "#f0e442";
    if (m === null) {
      g.fillText(`${name}: not found (gap)`, 10, (w / 40) * (i + 1.2));
      return;
    }
    g.beginPath();
    g.arc(m[0], m[1], w / 60, 0, 2 * Math.PI);
    g.stroke();
    g.fillText(name, m[0] + w / 45, m[1]);
  });
}
