<?xml version="1.0" encoding="UTF-8"?>
<!-- A console race (torcs -r) with one cpjax_bridge car on @CATEGORY@/@TRACK@, for
     cpjax.envs.torcs, which fills in the @...@ fields.  GPL-2+, see torcs/LICENSE. -->
<!DOCTYPE params SYSTEM "params.dtd">
<params name="cpjax race" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="cpjax race"/>
    <attstr name="description" val="cpjax console race"/>
    <attnum name="priority" val="10"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="@TRACK@"/>
      <attstr name="category" val="@CATEGORY@"/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Quick Race"/>
    </section>
  </section>
  <section name="Quick Race">
    <attnum name="distance" val="0"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="yes"/>
    <attstr name="display mode" val="results only"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="25"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
    <attnum name="laps" val="@LAPS@"/>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attstr name="focused module" val="cpjax_bridge"/>
    <attnum name="focused idx" val="0"/>
    <section name="1">
      <attnum name="idx" val="0"/>
      <attstr name="module" val="cpjax_bridge"/>
    </section>
  </section>
</params>
