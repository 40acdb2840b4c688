<?xml version="1.0" encoding="UTF-8"?>
<!-- cpjax_bridge robot definition (GPL-2+, see torcs/LICENSE): one driver, index 0.
     cpjax.envs.torcs writes a copy with the chosen car into its private $HOME/.torcs. -->
<!DOCTYPE params SYSTEM "../../libs/tgf/params.dtd">
<params name="cpjax_bridge" type="robotdef">
  <section name="Robots">
    <section name="index">
      <section name="0">
        <attstr name="name" val="cpjax_bridge"/>
        <attstr name="desc" val="steered over a UNIX socket by cpjax.envs.torcs"/>
        <attstr name="team" val="cpjax"/>
        <attstr name="author" val="cpjax"/>
        <attstr name="car name" val="@CAR@"/>
        <attnum name="race number" val="1"/>
        <attnum name="red" val="1.0"/>
        <attnum name="green" val="0.5"/>
        <attnum name="blue" val="0.0"/>
      </section>
    </section>
  </section>
</params>
