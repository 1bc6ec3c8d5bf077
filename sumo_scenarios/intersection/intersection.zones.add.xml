<?xml version="1.0" encoding="UTF-8"?>
<!-- OZ/CZ lane-area detectors of traffic light C: CZ 300.00 m before the stop line, OZ 500.00 m before the CZ; the MZ is the junction. -->
<additional xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/additional_file.xsd">
    <laneAreaDetector id="OZ_N2C_0" lane="N2C_0" pos="692.80" endPos="1192.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="CZ_N2C_0" lane="N2C_0" pos="1192.80" endPos="1492.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="OZ_E2C_0" lane="E2C_0" pos="692.80" endPos="1192.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="CZ_E2C_0" lane="E2C_0" pos="1192.80" endPos="1492.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="OZ_S2C_0" lane="S2C_0" pos="692.80" endPos="1192.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="CZ_S2C_0" lane="S2C_0" pos="1192.80" endPos="1492.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="OZ_W2C_0" lane="W2C_0" pos="692.80" endPos="1192.80" friendlyPos="true" period="86400" file="NUL"/>
    <laneAreaDetector id="CZ_W2C_0" lane="W2C_0" pos="1192.80" endPos="1492.80" friendlyPos="true" period="86400" file="NUL"/>
</additional>
