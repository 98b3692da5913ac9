<?xml version="1.0" encoding="UTF-8"?>
<!-- Person and vehicle flows over the four-arm crossing: every arm to every other arm, on foot (over the
     guessed sidewalks and crossings) and by car; about 100 pedestrians and 25 vehicles at once (bridge.py). -->
<routes>
    <vType id="car" vClass="passenger" length="4.5" maxSpeed="13.89"/>
    <flow id="v_NE" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="NC" to="CE"/>
    <flow id="v_NS" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="NC" to="CS"/>
    <flow id="v_NW" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="NC" to="CW"/>
    <flow id="v_EN" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="EC" to="CN"/>
    <flow id="v_ES" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="EC" to="CS"/>
    <flow id="v_EW" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="EC" to="CW"/>
    <flow id="v_SN" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="SC" to="CN"/>
    <flow id="v_SE" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="SC" to="CE"/>
    <flow id="v_SW" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="SC" to="CW"/>
    <flow id="v_WN" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="WC" to="CN"/>
    <flow id="v_WE" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="WC" to="CE"/>
    <flow id="v_WS" type="car" begin="0" end="3600" period="exp(0.038)" departLane="best" departSpeed="max" from="WC" to="CS"/>
    <personFlow id="p_NE" begin="0" end="3600" period="exp(0.062)">
        <walk from="NC" to="CE"/>
    </personFlow>
    <personFlow id="p_NS" begin="0" end="3600" period="exp(0.062)">
        <walk from="NC" to="CS"/>
    </personFlow>
    <personFlow id="p_NW" begin="0" end="3600" period="exp(0.062)">
        <walk from="NC" to="CW"/>
    </personFlow>
    <personFlow id="p_EN" begin="0" end="3600" period="exp(0.062)">
        <walk from="EC" to="CN"/>
    </personFlow>
    <personFlow id="p_ES" begin="0" end="3600" period="exp(0.062)">
        <walk from="EC" to="CS"/>
    </personFlow>
    <personFlow id="p_EW" begin="0" end="3600" period="exp(0.062)">
        <walk from="EC" to="CW"/>
    </personFlow>
    <personFlow id="p_SN" begin="0" end="3600" period="exp(0.062)">
        <walk from="SC" to="CN"/>
    </personFlow>
    <personFlow id="p_SE" begin="0" end="3600" period="exp(0.062)">
        <walk from="SC" to="CE"/>
    </personFlow>
    <personFlow id="p_SW" begin="0" end="3600" period="exp(0.062)">
        <walk from="SC" to="CW"/>
    </personFlow>
    <personFlow id="p_WN" begin="0" end="3600" period="exp(0.062)">
        <walk from="WC" to="CN"/>
    </personFlow>
    <personFlow id="p_WE" begin="0" end="3600" period="exp(0.062)">
        <walk from="WC" to="CE"/>
    </personFlow>
    <personFlow id="p_WS" begin="0" end="3600" period="exp(0.062)">
        <walk from="WC" to="CS"/>
    </personFlow>
</routes>
