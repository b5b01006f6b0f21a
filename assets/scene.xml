<mujoco model="MyoDex {object}">
<!--
  The project's composition of a MyoDM scene: MyoSuite's table-top MyoHand on its 6-DoF arm mount,
  the object_sim defaults and one ContactDB object on six joints (three slides, three hinges).
  It reproduces MyoSuite 2.12.2's myohand_object.xml element for element, so that the compiled
  model is identical to the one MyoSuite's TrackEnv steps. It is rendered into the asset cache
  beside myohand_tabletop.xml, because that file's include and mesh paths are relative to it.
-->
    <include file="myohand_tabletop.xml"/>
    <include file="../../../../simhive/object_sim/common.xml"/>
    <include file="../../../../simhive/object_sim/{object}/assets.xml"/>

    <worldbody>
        <body name="{object}" pos="0.00 0.0 .035" childclass="grab">
            <joint name="OBJTx" pos="0 0 0" axis="1 0 0" type="slide"/>
            <joint name="OBJTy" pos="0 0 0" axis="0 1 0" type="slide"/>
            <joint name="OBJTz" pos="0 0 0" axis="0 0 1" type="slide"/>
            <joint name="OBJRx" pos="0 0 0" axis="1 0 0"/>
            <joint name="OBJRy" pos="0 0 0" axis="0 1 0"/>
            <joint name="OBJRz" pos="0 0 0" axis="0 0 1"/>
            <include file="../../../../simhive/object_sim/{object}/body.xml"/>
        </body>
    </worldbody>
</mujoco>
