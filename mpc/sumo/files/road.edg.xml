<?xml version="1.0" encoding="UTF-8"?>
<!-- "ego": the co-simulated vehicle and SUMO background traffic; "reference": SUMO's own CC vehicle, alone.
     Single lane each, speed limit 36.11 m/s (130 km/h). -->
<edges>
    <edge id="ego" from="ego_start" to="ego_end" numLanes="1" speed="36.11"/>
    <edge id="reference" from="reference_start" to="reference_end" numLanes="1" speed="36.11"/>
</edges>
