"""The pipeline core: readings in, accuracy indices, integrity marks, the fused fix and
sentences out.  Pure: no thread, no device, no clock but the data's own time.

records (the typed values on every arrow) → sampler (ticks) → estimator (m, E, r, L) →
integrity (A/P/D/V) → fusion (the fused fix) → alerts → emitter (NMEA sentences);
pipeline strings them together.  sentences holds the NMEA 0183 framing and checksum,
geometry the WGS-84 radii and angle rules, clock the time the data keeps.
"""
