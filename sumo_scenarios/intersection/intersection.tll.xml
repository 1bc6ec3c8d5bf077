<?xml version="1.0" encoding="UTF-8"?>
<tlLogics>
    <tlLogic id="C" type="static" programID="0" offset="0">
        <phase duration="30.00" state="GGgrrrGGgrrr" name="NS green"/>
        <phase duration="3.00" state="yyyrrryyyrrr" name="NS yellow"/>
        <phase duration="2.00" state="rrrrrrrrrrrr" name="NS all-red"/>
        <phase duration="30.00" state="rrrGGgrrrGGg" name="EW green"/>
        <phase duration="3.00" state="rrryyyrrryyy" name="EW yellow"/>
        <phase duration="2.00" state="rrrrrrrrrrrr" name="EW all-red"/>
    </tlLogic>
    <connection from="N2C" to="C2W" fromLane="0" toLane="0" tl="C" linkIndex="0"/>
    <connection from="N2C" to="C2S" fromLane="0" toLane="0" tl="C" linkIndex="1"/>
    <connection from="N2C" to="C2E" fromLane="0" toLane="0" tl="C" linkIndex="2"/>
    <connection from="E2C" to="C2N" fromLane="0" toLane="0" tl="C" linkIndex="3"/>
    <connection from="E2C" to="C2W" fromLane="0" toLane="0" tl="C" linkIndex="4"/>
    <connection from="E2C" to="C2S" fromLane="0" toLane="0" tl="C" linkIndex="5"/>
    <connection from="S2C" to="C2E" fromLane="0" toLane="0" tl="C" linkIndex="6"/>
    <connection from="S2C" to="C2N" fromLane="0" toLane="0" tl="C" linkIndex="7"/>
    <connection from="S2C" to="C2W" fromLane="0" toLane="0" tl="C" linkIndex="8"/>
    <connection from="W2C" to="C2S" fromLane="0" toLane="0" tl="C" linkIndex="9"/>
    <connection from="W2C" to="C2E" fromLane="0" toLane="0" tl="C" linkIndex="10"/>
    <connection from="W2C" to="C2N" fromLane="0" toLane="0" tl="C" linkIndex="11"/>
</tlLogics>
